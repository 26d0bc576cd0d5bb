"""WGS84 tangent planes for the GNSS tools (x east, y north, z up), as src/output/geodetic.rs has them."""

import math

A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)


def to_ecef(lat_deg, lon_deg, h_m):
    slat, clat = math.sin(math.radians(lat_deg)), math.cos(math.radians(lat_deg))
    slon, clon = math.sin(math.radians(lon_deg)), math.cos(math.radians(lon_deg))
    n = A / math.sqrt(1.0 - E2 * slat * slat)
    return ((n + h_m) * clat * clon, (n + h_m) * clat * slon, (n * (1.0 - E2) + h_m) * slat)


def from_ecef(p):
    horizontal = math.hypot(p[0], p[1])
    lon = math.atan2(p[1], p[0])
    lat = math.atan2(p[2], horizontal * (1.0 - E2))
    for _ in range(8):
        s = math.sin(lat)
        n = A / math.sqrt(1.0 - E2 * s * s)
        lat = math.atan2(p[2] + E2 * n * s, horizontal)
    s, c = math.sin(lat), math.cos(lat)
    h = horizontal * c + p[2] * s - A * math.sqrt(1.0 - E2 * s * s)
    return math.degrees(lat), math.degrees(lon), h


class Plane:
    """East-north-up at a WGS84 point (latitude, longitude degrees; ellipsoidal height m)."""

    def __init__(self, lat_deg, lon_deg, h_m):
        self.origin = (lat_deg, lon_deg, h_m)
        self.ecef = to_ecef(lat_deg, lon_deg, h_m)
        slat, clat = math.sin(math.radians(lat_deg)), math.cos(math.radians(lat_deg))
        slon, clon = math.sin(math.radians(lon_deg)), math.cos(math.radians(lon_deg))
        self.basis = ((-slon, clon, 0.0), (-slat * clon, -slat * slon, clat), (clat * clon, clat * slon, slat))

    def to_geodetic(self, e, n, u=0.0):
        p = [self.ecef[i] + self.basis[0][i] * e + self.basis[1][i] * n + self.basis[2][i] * u for i in range(3)]
        return from_ecef(p)

    def to_local(self, lat_deg, lon_deg, h_m):
        p = to_ecef(lat_deg, lon_deg, h_m)
        d = [p[i] - self.ecef[i] for i in range(3)]
        return tuple(sum(self.basis[r][i] * d[i] for i in range(3)) for r in range(3))


def truth_enu(pose, heading_deg):
    """A truth pose of the simulator's first-scan frame in east-north, the first scan facing `heading_deg`
    (clockwise from north)."""
    a = math.radians(90.0 - heading_deg)
    c, s = math.cos(a), math.sin(a)
    return (c * pose[0] - s * pose[1], s * pose[0] + c * pose[1])


def parse_origin(text):
    v = [float(x) for x in text.split(",")]
    if len(v) != 3:
        raise SystemExit("--origin: expected LAT,LON,HEIGHT (degrees, degrees, m above the ellipsoid)")
    return v
