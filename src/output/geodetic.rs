//! Map frame <-> NED and local tangent plane <-> WGS84.
//!
//! Method: WGS84 ellipsoid (a = 6 378 137 m, f = 1/298.257223563). A map point is rotated about z by the
//! configured yaw of the map x axis into true ENU (x east, y north, z up) at the origin, ENU is rotated into
//! ECEF with the origin's latitude and longitude and added to the origin's ECEF position, and ECEF is
//! converted to latitude, longitude and ellipsoidal height by fixed-point iteration on the latitude
//! (sub-millimetre after a few steps away from the poles). The inverse runs the same steps backwards.

use super::terms::wrap_pi;
use crate::fix::{Fix, LiveFix};
use crate::map::GeodeticOrigin;
use std::f64::consts::FRAC_PI_2;

/// WGS84 semi-major axis, m.
pub(crate) const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub(crate) const WGS84_F: f64 = 1.0 / 298.257_223_563;
const E2: f64 = WGS84_F * (2.0 - WGS84_F);

/// A WGS84 position.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Geodetic {
    /// Latitude in degrees, north positive.
    pub lat_deg: f64,
    /// Longitude in degrees, east positive.
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid in metres.
    pub alt_m: f64,
    /// Geoid separation N in metres (ellipsoid height minus mean-sea-level height); 0 if unknown,
    /// which makes "MSL" outputs carry the ellipsoid height.
    pub geoid_separation_m: f64,
}

impl Geodetic {
    /// Height above mean sea level in metres (`alt_m - geoid_separation_m`).
    pub(crate) fn msl_alt_m(&self) -> f64 {
        self.alt_m - self.geoid_separation_m
    }
}

/// The map frame as the outputs see it: the orientation of its axes, and its tie to WGS84 when the
/// map (or `[geodetic]`) has an origin. Fixes are planar: a map position has z = 0.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MapFrame {
    /// Orientation of the map axes, for the conversions to north-east-down.
    pub axes: MapAxes,
    /// The tangent plane at the origin, when there is one.
    pub(crate) plane: Option<LocalTangentPlane>,
}

impl MapFrame {
    /// The frame of a map with an optional WGS84 origin (heading: map x axis, degrees clockwise
    /// from north).
    pub fn new(origin: Option<GeodeticOrigin>) -> Result<Self, GeodeticError> {
        let axes = MapAxes { x_axis_yaw_rad: origin.map_or(0.0, |o| FRAC_PI_2 - o.heading_deg.to_radians()) };
        let plane = origin
            .map(|o| {
                let at = Geodetic { lat_deg: o.lat_deg, lon_deg: o.lon_deg, alt_m: o.alt_m, geoid_separation_m: 0.0 };
                LocalTangentPlane::new(at, axes)
            })
            .transpose()?;
        Ok(MapFrame { axes, plane })
    }

    /// The frame of a tangent plane.
    pub fn on(plane: LocalTangentPlane) -> Self {
        MapFrame { axes: plane.axes(), plane: Some(plane) }
    }

    /// The position of `fix` in WGS84, when the frame has an origin.
    pub fn geodetic(&self, fix: &Fix) -> Option<Geodetic> {
        self.plane.as_ref().map(|p| p.to_geodetic([fix.position[0], fix.position[1], 0.0]))
    }

    /// The fix of `fix` and its WGS84 position; None for a no-fix or a frame without an origin.
    pub(crate) fn located<'a>(&self, fix: &'a LiveFix) -> Option<(&'a Fix, Geodetic)> {
        let f = self.placed(fix)?;
        Some((f, self.geodetic(f)?))
    }

    /// The fix of `fix` when the frame has an origin (a WGS84 position exists), without
    /// converting it; None for a no-fix or a frame without an origin.
    pub(crate) fn placed<'a>(&self, fix: &'a LiveFix) -> Option<&'a Fix> {
        fix.fix.as_ref().ok().filter(|_| self.plane.is_some())
    }

    /// The position of `fix` in north-east-down (m).
    pub(crate) fn ned(&self, fix: &Fix) -> [f64; 3] {
        self.axes.map_to_ned([fix.position[0], fix.position[1], 0.0])
    }
}

/// Orientation of the map axes relative to true east-north-up.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MapAxes {
    /// ENU yaw of the map +x axis, radians counter-clockwise from true east: 0 means map x points east and
    /// map y north; π/2 means map x points north and map y west.
    pub x_axis_yaw_rad: f64,
}

impl MapAxes {
    /// Map frame vector to true ENU.
    pub(crate) fn map_to_enu(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.x_axis_yaw_rad.sin_cos();
        [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]
    }

    /// True ENU vector to the map frame.
    pub fn enu_to_map(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.x_axis_yaw_rad.sin_cos();
        [c * p[0] + s * p[1], -s * p[0] + c * p[1], p[2]]
    }

    /// Map frame vector to NED (x north, y east, z down), as MAVLink local frames want.
    pub(crate) fn map_to_ned(&self, p: [f64; 3]) -> [f64; 3] {
        let enu = self.map_to_enu(p);
        [enu[1], enu[0], -enu[2]]
    }

    /// Map yaw (counter-clockwise from map +x) to NED yaw (clockwise from true north), wrapped to (-π, π].
    pub fn yaw_map_to_ned(&self, yaw_map_rad: f64) -> f64 {
        wrap_pi(FRAC_PI_2 - (yaw_map_rad + self.x_axis_yaw_rad))
    }

    /// Map (x, y) covariance to (north, east) covariance.
    pub fn cov_map_to_ne(&self, cov: &[[f64; 2]; 2]) -> [[f64; 2]; 2] {
        let (s, c) = self.x_axis_yaw_rad.sin_cos();
        // ENU = R map, R = [[c, -s], [s, c]]; Σ_enu = R Σ Rᵀ.
        let r = [[c, -s], [s, c]];
        let mut enu = [[0.0; 2]; 2];
        for (i, row) in enu.iter_mut().enumerate() {
            for (j, out) in row.iter_mut().enumerate() {
                *out = (0..2).map(|k| (0..2).map(|l| r[i][k] * cov[k][l] * r[j][l]).sum::<f64>()).sum();
            }
        }
        [[enu[1][1], enu[1][0]], [enu[0][1], enu[0][0]]]
    }
}

/// WGS84 latitude, longitude (degrees) and ellipsoidal height (m) to ECEF (m).
pub(crate) fn geodetic_to_ecef(lat_deg: f64, lon_deg: f64, h_m: f64) -> [f64; 3] {
    let (slat, clat) = lat_deg.to_radians().sin_cos();
    let (slon, clon) = lon_deg.to_radians().sin_cos();
    let n = WGS84_A / (1.0 - E2 * slat * slat).sqrt();
    [(n + h_m) * clat * clon, (n + h_m) * clat * slon, (n * (1.0 - E2) + h_m) * slat]
}

/// ECEF (m) to WGS84 (latitude degrees, longitude degrees, ellipsoidal height m).
pub(crate) fn ecef_to_geodetic(p: [f64; 3]) -> (f64, f64, f64) {
    let horizontal = p[0].hypot(p[1]);
    let lon = p[1].atan2(p[0]);
    let mut lat = p[2].atan2(horizontal * (1.0 - E2));
    for _ in 0..8 {
        let s = lat.sin();
        let n = WGS84_A / (1.0 - E2 * s * s).sqrt();
        lat = (p[2] + E2 * n * s).atan2(horizontal);
    }
    let (s, c) = lat.sin_cos();
    let h = horizontal * c + p[2] * s - WGS84_A * (1.0 - E2 * s * s).sqrt();
    (lat.to_degrees(), lon.to_degrees(), h)
}

/// Rows are the ENU axes expressed in ECEF at (lat, lon).
fn enu_basis(lat_deg: f64, lon_deg: f64) -> [[f64; 3]; 3] {
    let (slat, clat) = lat_deg.to_radians().sin_cos();
    let (slon, clon) = lon_deg.to_radians().sin_cos();
    [[-slon, clon, 0.0], [-slat * clon, -slat * slon, clat], [clat * clon, clat * slon, slat]]
}

/// Error building a [`LocalTangentPlane`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeodeticError {
    /// Latitude outside [-89.9, 89.9] degrees, longitude outside [-180, 180] or a non-finite value.
    #[error("invalid map origin: lat {lat_deg}, lon {lon_deg}, alt {alt_m}")]
    InvalidOrigin {
        /// Latitude, degrees.
        lat_deg: f64,
        /// Longitude, degrees.
        lon_deg: f64,
        /// Ellipsoidal height, m.
        alt_m: f64,
    },
}

/// A map frame anchored on the earth: origin, axes and geoid separation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalTangentPlane {
    origin: Geodetic,
    axes: MapAxes,
    origin_ecef: [f64; 3],
    basis: [[f64; 3]; 3],
}

impl LocalTangentPlane {
    /// Anchors the map origin at `origin` (ellipsoidal height; its geoid separation is copied into every
    /// converted position) with map axes `axes`. Polar origins are refused.
    pub fn new(origin: Geodetic, axes: MapAxes) -> Result<Self, GeodeticError> {
        let ok = origin.lat_deg.abs() <= 89.9
            && origin.lon_deg.abs() <= 180.0
            && origin.alt_m.is_finite()
            && origin.geoid_separation_m.is_finite()
            && axes.x_axis_yaw_rad.is_finite();
        if !ok {
            return Err(GeodeticError::InvalidOrigin {
                lat_deg: origin.lat_deg,
                lon_deg: origin.lon_deg,
                alt_m: origin.alt_m,
            });
        }
        Ok(LocalTangentPlane {
            origin,
            axes,
            origin_ecef: geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m),
            basis: enu_basis(origin.lat_deg, origin.lon_deg),
        })
    }

    /// The map axes.
    pub(crate) fn axes(&self) -> MapAxes {
        self.axes
    }

    /// The origin.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// Map frame point (m) to WGS84.
    pub fn to_geodetic(&self, local: [f64; 3]) -> Geodetic {
        let enu = self.axes.map_to_enu(local);
        let b = &self.basis;
        let mut ecef = self.origin_ecef;
        for (i, value) in ecef.iter_mut().enumerate() {
            *value += b[0][i] * enu[0] + b[1][i] * enu[1] + b[2][i] * enu[2];
        }
        let (lat_deg, lon_deg, alt_m) = ecef_to_geodetic(ecef);
        Geodetic { lat_deg, lon_deg, alt_m, geoid_separation_m: self.origin.geoid_separation_m }
    }

    /// WGS84 position to a map frame point (m); the geoid separation of `g` is ignored.
    pub fn to_local(&self, g: &Geodetic) -> [f64; 3] {
        let ecef = geodetic_to_ecef(g.lat_deg, g.lon_deg, g.alt_m);
        let d = [ecef[0] - self.origin_ecef[0], ecef[1] - self.origin_ecef[1], ecef[2] - self.origin_ecef[2]];
        let b = &self.basis;
        let enu = [0, 1, 2].map(|r| b[r][0] * d[0] + b[r][1] * d[1] + b[r][2] * d[2]);
        self.axes.enu_to_map(enu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin(lat_deg: f64, lon_deg: f64) -> Geodetic {
        Geodetic { lat_deg, lon_deg, alt_m: 120.0, geoid_separation_m: 47.0 }
    }

    #[test]
    fn round_trip_under_a_millimetre_at_10_km() {
        for (lat, lon) in [(47.3977, 8.5456), (-33.86, 151.21), (0.0, 0.0), (70.0, -150.0), (89.0, 179.9)] {
            for yaw in [0.0, 0.7, -2.5] {
                let ltp = LocalTangentPlane::new(origin(lat, lon), MapAxes { x_axis_yaw_rad: yaw }).unwrap();
                for p in [[10_000.0, 0.0, 0.0], [-7071.0, 7071.0, 50.0], [3.0, -9999.0, -30.0], [0.0, 0.0, 0.0]] {
                    let back = ltp.to_local(&ltp.to_geodetic(p));
                    let err = ((back[0] - p[0]).powi(2) + (back[1] - p[1]).powi(2) + (back[2] - p[2]).powi(2)).sqrt();
                    assert!(err < 1e-3, "lat {lat} yaw {yaw} p {p:?}: {err} m");
                }
            }
        }
    }

    #[test]
    fn known_directions() {
        let ltp = LocalTangentPlane::new(origin(45.0, 10.0), MapAxes::default()).unwrap();
        // 1 km north: latitude grows by ~1000 / 111 132 m per degree at 45°.
        let g = ltp.to_geodetic([0.0, 1000.0, 0.0]);
        assert!((g.lat_deg - 45.0 - 1000.0 / 111_132.0).abs() < 2e-5, "{g:?}");
        assert!((g.lon_deg - 10.0).abs() < 1e-9);
        let g = ltp.to_geodetic([1000.0, 0.0, 0.0]);
        assert!(g.lon_deg > 10.0 && (g.lat_deg - 45.0).abs() < 1e-4);
        assert!((ltp.to_geodetic([0.0, 0.0, 5.0]).alt_m - 125.0).abs() < 1e-6);
        // Map x pointing north.
        let north = LocalTangentPlane::new(origin(45.0, 10.0), MapAxes { x_axis_yaw_rad: FRAC_PI_2 }).unwrap();
        let g = north.to_geodetic([1000.0, 0.0, 0.0]);
        assert!(g.lat_deg > 45.0 && (g.lon_deg - 10.0).abs() < 1e-9);
    }

    #[test]
    fn ecef_reference_point() {
        // Equator, prime meridian, sea level.
        let p = geodetic_to_ecef(0.0, 0.0, 0.0);
        assert!((p[0] - WGS84_A).abs() < 1e-6 && p[1].abs() < 1e-6 && p[2].abs() < 1e-6);
        // Pole: b = a (1 - f).
        let p = geodetic_to_ecef(90.0, 0.0, 0.0);
        assert!((p[2] - WGS84_A * (1.0 - WGS84_F)).abs() < 1e-6);
    }

    #[test]
    fn ned_conversions() {
        let axes = MapAxes::default();
        assert_eq!(axes.map_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0]);
        // Facing map +x (east) is NED yaw 90°.
        assert!((axes.yaw_map_to_ned(0.0) - FRAC_PI_2).abs() < 1e-12);
        let rotated = MapAxes { x_axis_yaw_rad: FRAC_PI_2 };
        let ned = rotated.map_to_ned([1.0, 0.0, 0.0]);
        assert!((ned[0] - 1.0).abs() < 1e-12 && ned[1].abs() < 1e-12);
        assert!(rotated.yaw_map_to_ned(0.0).abs() < 1e-12);
        let cov = rotated.cov_map_to_ne(&[[4.0, 0.5], [0.5, 1.0]]);
        // Map x is north: north variance 4, east = -map y so the cross term flips sign.
        assert!((cov[0][0] - 4.0).abs() < 1e-12 && (cov[1][1] - 1.0).abs() < 1e-12);
        assert!((cov[0][1] + 0.5).abs() < 1e-12 && (cov[1][0] + 0.5).abs() < 1e-12);
        assert_eq!(axes.cov_map_to_ne(&[[4.0, 0.5], [0.5, 1.0]]), [[1.0, 0.5], [0.5, 4.0]]);
    }

    #[test]
    fn rejects_bad_origin() {
        assert!(LocalTangentPlane::new(origin(90.0, 0.0), MapAxes::default()).is_err());
        assert!(LocalTangentPlane::new(origin(f64::NAN, 0.0), MapAxes::default()).is_err());
    }
}
