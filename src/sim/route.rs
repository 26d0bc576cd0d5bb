//! The drive through the town: a closed loop driven twice, revisiting places.
//!
//! The loop follows street centre lines around a rectangle of blocks, counter-clockwise, with
//! rounded corners; arc length `s` starts in the middle of its southern edge, heading east.
//! The drive, at constant speed but for the U-turn:
//!
//! 1. lap 1: the whole loop on the centre line;
//! 2. lap 2, first quarter: on the centre line again (same place, same direction);
//! 3. then a lane change over 30 m to `lateral_offset_m` (positive: left) up to half the loop;
//! 4. a U-turn (half circle) to `reverse_offset_m`, braked into and driven at the speed its radius
//!    allows (`turn_lateral_accel_mps2`), then accelerating again (`speed_change_mps2`);
//! 5. back along the first half of the loop in the opposite direction, to the start.
//!
//! Poses are planar (x, y, yaw) with z the ground height plus the sensor's mounting height.
//! Lateral offsets are measured to the left of the loop's own direction.

use core::f64::consts::{FRAC_PI_2, PI};
use std::io::{self, Write};

use super::world::{Ground, TownConfig, Vec3};

/// Lane change length (m).
const LANE_CHANGE_M: f64 = 30.0;
/// Step of the finite differences that give the heading (m).
const HEADING_STEP_M: f64 = 0.05;

/// Position and heading of the sensor at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Time since the start of the drive (s).
    pub(crate) t: f64,
    /// East (m).
    pub x: f64,
    /// North (m).
    pub y: f64,
    /// Up (m): ground height plus mounting height.
    pub(crate) z: f64,
    /// Heading, counter-clockwise from +x (rad).
    pub yaw: f64,
    /// Gradient `(dz/dx, dz/dy)` of the ground the car stands on, which tilts the sensor with it
    /// (zero: level; the car follows the ground only on hills, `simulate --hills`).
    pub(crate) slope: [f64; 2],
}

impl Pose {
    /// The sensor's axes in the world: forward (the heading, along the ground), left, up (the
    /// ground's normal).
    pub(crate) fn axes(&self) -> [Vec3; 3] {
        let (s, c) = self.yaw.sin_cos();
        let [gx, gy] = self.slope;
        let forward = Vec3::new(c, s, gx * c + gy * s).normalize();
        let up = Vec3::new(-gx, -gy, 1.0).normalize();
        [forward, up.cross(&forward), up]
    }

    /// The KITTI `pose.txt` line of this pose relative to `origin` (`origin^-1 * self`):
    /// 12 values of the row-major 3x4 matrix `[R | t]`; the planar position is values 3 and 7.
    pub(crate) fn kitti_line(&self, origin: &Pose) -> String {
        if self.slope != [0.0; 2] || origin.slope != [0.0; 2] {
            let (a0, a) = (origin.axes(), self.axes());
            let d = Vec3::new(self.x - origin.x, self.y - origin.y, self.z - origin.z);
            let r = |i: usize, j: usize| a0[i].dot(&a[j]);
            let t = |i: usize| a0[i].dot(&d);
            let m = [r(0, 0), r(0, 1), r(0, 2), t(0), r(1, 0), r(1, 1), r(1, 2), t(1), r(2, 0), r(2, 1), r(2, 2), t(2)];
            return m.iter().map(|v| kitti_number(*v)).collect::<Vec<_>>().join(" ");
        }
        let (s0, c0) = origin.yaw.sin_cos();
        let (dx, dy, dz) = (self.x - origin.x, self.y - origin.y, self.z - origin.z);
        let (x, y) = (c0 * dx + s0 * dy, -s0 * dx + c0 * dy);
        let (s, c) = (self.yaw - origin.yaw).sin_cos();
        let m = [c, -s, 0.0, x, s, c, 0.0, y, 0.0, 0.0, 1.0, dz];
        m.iter().map(|v| kitti_number(*v)).collect::<Vec<_>>().join(" ")
    }
}

/// `%e` formatting as in KITTI files: `1.234560e+00`.
fn kitti_number(v: f64) -> String {
    let v = if v == 0.0 { 0.0 } else { v }; // no "-0"
    let s = format!("{v:.6e}");
    match s.split_once('e') {
        Some((mantissa, exp)) => {
            let e: i32 = exp.parse().unwrap_or(0);
            format!("{mantissa}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
        }
        None => s,
    }
}

/// Route settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RouteConfig {
    /// Driving speed (m/s).
    pub(crate) speed_mps: f64,
    /// Sensor height above the ground (m).
    pub(crate) mount_height_m: f64,
    /// Corner radius of the loop (m).
    pub(crate) corner_radius_m: f64,
    /// Lateral offset of lap 2 after its first quarter (m, left positive).
    pub(crate) lateral_offset_m: f64,
    /// Lateral offset of the return leg driven in the opposite direction (m, left of the loop's direction).
    pub(crate) reverse_offset_m: f64,
    /// Largest lateral acceleration in the U-turn (m/s^2): its speed is at most sqrt(this x radius).
    pub(crate) turn_lateral_accel_mps2: f64,
    /// Braking into the U-turn and accelerating out of it (m/s^2).
    pub(crate) speed_change_mps2: f64,
}

impl Default for RouteConfig {
    fn default() -> Self {
        RouteConfig {
            speed_mps: 8.0,
            mount_height_m: 1.73,
            corner_radius_m: 8.0,
            lateral_offset_m: 3.0,
            reverse_offset_m: -1.5,
            // A car's brisk driving: 0.3 g in the turn, 0.2 g braking and accelerating.
            turn_lateral_accel_mps2: 3.0,
            speed_change_mps2: 2.0,
        }
    }
}

/// A piece of the loop's centre line.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Piece {
    Line {
        start: [f64; 2],
        heading: f64,
        len: f64,
    },
    /// Counter-clockwise arc from angle `a0`.
    Arc {
        center: [f64; 2],
        radius: f64,
        a0: f64,
        len: f64,
    },
}

impl Piece {
    fn len(&self) -> f64 {
        match *self {
            Piece::Line { len, .. } | Piece::Arc { len, .. } => len,
        }
    }

    /// Point and heading at `u` metres into the piece.
    fn at(&self, u: f64) -> ([f64; 2], f64) {
        match *self {
            Piece::Line { start, heading, .. } => {
                let (s, c) = heading.sin_cos();
                ([start[0] + u * c, start[1] + u * s], heading)
            }
            Piece::Arc { center, radius, a0, .. } => {
                let a = a0 + u / radius;
                let (s, c) = a.sin_cos();
                ([center[0] + radius * c, center[1] + radius * s], a + FRAC_PI_2)
            }
        }
    }
}

/// One stretch of the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Leg {
    /// Along the loop from arc length `s0` to `s1` (backwards when `s1 < s0`), the lateral
    /// offset blending from `offset0` to `offset1` over the first [`LANE_CHANGE_M`].
    Loop { s0: f64, s1: f64, offset0: f64, offset1: f64 },
    /// A half circle from angle `a0`, clockwise (`dir` -1) or counter-clockwise (+1).
    Turn { center: [f64; 2], radius: f64, a0: f64, dir: f64 },
}

/// A stretch of constant acceleration of the speed profile: from distance `u0` and time `t0` at
/// speed `v0`, accelerating at `a`, for `len` metres.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Zone {
    u0: f64,
    t0: f64,
    v0: f64,
    a: f64,
    len: f64,
}

impl Zone {
    fn duration(&self) -> f64 {
        if self.a == 0.0 {
            self.len / self.v0
        } else {
            ((self.v0 * self.v0 + 2.0 * self.a * self.len).max(0.0).sqrt() - self.v0) / self.a
        }
    }

    /// Distance driven `tau` seconds into the zone (held at its end).
    fn distance(&self, tau: f64) -> f64 {
        let tau = tau.clamp(0.0, self.duration());
        self.u0 + (self.v0 * tau + 0.5 * self.a * tau * tau).clamp(0.0, self.len)
    }
}

/// Distance driven over time: cruising, braking into the U-turn between `turn_start` and
/// `turn_end` (m), through it at the speed its radius allows, accelerating out of it, cruising.
#[derive(Debug, Clone, PartialEq)]
struct SpeedProfile {
    zones: Vec<Zone>,
}

impl SpeedProfile {
    fn new(config: &RouteConfig, turn_start: f64, turn_end: f64, radius: f64, total_len: f64) -> Self {
        let v = config.speed_mps;
        let v_turn = v.min((config.turn_lateral_accel_mps2 * radius).sqrt());
        let a = config.speed_change_mps2;
        let ramp = (v * v - v_turn * v_turn) / (2.0 * a);
        let brake_start = (turn_start - ramp).max(0.0);
        let v_entry = (v_turn * v_turn + 2.0 * a * (turn_start - brake_start)).sqrt();
        let accel_end = (turn_end + ramp).min(total_len);
        let stretches = [
            (brake_start, v, 0.0),
            (turn_start - brake_start, v_entry, -a),
            (turn_end - turn_start, v_turn, 0.0),
            (accel_end - turn_end, v_turn, a),
            (total_len - accel_end, v, 0.0),
        ];
        let (mut u0, mut t0, mut zones) = (0.0, 0.0, Vec::with_capacity(stretches.len()));
        for (len, v0, a) in stretches {
            if len > 0.0 {
                let zone = Zone { u0, t0, v0, a, len };
                t0 += zone.duration();
                u0 += len;
                zones.push(zone);
            }
        }
        SpeedProfile { zones }
    }

    fn duration_s(&self) -> f64 {
        self.zones.last().map_or(0.0, |z| z.t0 + z.duration())
    }

    /// Distance driven after `t` seconds.
    fn distance(&self, t: f64) -> f64 {
        let zone = self.zones.iter().rev().find(|z| z.t0 <= t).or(self.zones.first());
        zone.map_or(0.0, |z| z.distance(t - z.t0))
    }
}

/// The loop and the drive along it.
#[derive(Debug, Clone)]
pub struct Route {
    config: RouteConfig,
    ground: Ground,
    pieces: Vec<Piece>,
    loop_len: f64,
    legs: Vec<(Leg, f64)>,
    total_len: f64,
    speed: SpeedProfile,
}

impl Route {
    /// The drive around the blocks between street lines 1 and `blocks - 1` of the town
    /// (the whole town's interior: at least 3 x 2 blocks are needed for a ring of blocks around it).
    pub(crate) fn new(town: &TownConfig, ground: Ground, config: RouteConfig) -> Route {
        let p = town.pitch();
        let (xa, xb) = (p, (town.blocks_x.max(2) - 1) as f64 * p);
        let (ya, yb) = (p, (town.blocks_y.max(2) - 1) as f64 * p);
        let (xb, yb) = (xb.max(xa + 2.0 * p), yb.max(ya + p));
        let r = config.corner_radius_m.clamp(0.5, (xb - xa).min(yb - ya) / 2.0);
        let xm = (xa + xb) / 2.0;
        let (w, h) = (xb - xa - 2.0 * r, yb - ya - 2.0 * r);
        let q = FRAC_PI_2 * r;
        let pieces = vec![
            Piece::Line { start: [xm, ya], heading: 0.0, len: xb - r - xm },
            Piece::Arc { center: [xb - r, ya + r], radius: r, a0: -FRAC_PI_2, len: q },
            Piece::Line { start: [xb, ya + r], heading: FRAC_PI_2, len: h },
            Piece::Arc { center: [xb - r, yb - r], radius: r, a0: 0.0, len: q },
            Piece::Line { start: [xb - r, yb], heading: PI, len: w },
            Piece::Arc { center: [xa + r, yb - r], radius: r, a0: FRAC_PI_2, len: q },
            Piece::Line { start: [xa, yb - r], heading: -FRAC_PI_2, len: h },
            Piece::Arc { center: [xa + r, ya + r], radius: r, a0: PI, len: q },
            Piece::Line { start: [xa + r, ya], heading: 0.0, len: xm - xa - r },
        ];
        let loop_len: f64 = pieces.iter().map(Piece::len).sum();
        let half = loop_len / 2.0;
        let (lat, rev) = (config.lateral_offset_m, config.reverse_offset_m);
        // The U-turn: a half circle joining offset `lat` to offset `rev` across the centre line at s = L/2
        // (the middle of the northern edge, heading west; left is south).
        // Leaving at offset `lat` (y = yb - lat) heading west, ending at y = yb - rev heading east.
        let radius = ((lat - rev) / 2.0).abs().max(0.5);
        let turn_center = [xm, yb - (lat + rev) / 2.0];
        let (a0, dir) = if lat > rev { (-FRAC_PI_2, -1.0) } else { (FRAC_PI_2, 1.0) };
        let legs = [
            Leg::Loop { s0: 0.0, s1: loop_len, offset0: 0.0, offset1: 0.0 },
            Leg::Loop { s0: 0.0, s1: loop_len / 4.0, offset0: 0.0, offset1: 0.0 },
            Leg::Loop { s0: loop_len / 4.0, s1: half, offset0: 0.0, offset1: lat },
            Leg::Turn { center: turn_center, radius, a0, dir },
            Leg::Loop { s0: half, s1: 0.0, offset0: rev, offset1: rev },
        ];
        let legs: Vec<(Leg, f64)> = legs
            .into_iter()
            .map(|leg| {
                let len = match leg {
                    Leg::Loop { s0, s1, .. } => (s1 - s0).abs(),
                    Leg::Turn { radius, .. } => PI * radius,
                };
                (leg, len)
            })
            .collect();
        let total_len = legs.iter().map(|l| l.1).sum();
        let turn_start: f64 = legs[..3].iter().map(|l| l.1).sum();
        let speed = SpeedProfile::new(&config, turn_start, turn_start + legs[3].1, radius, total_len);
        Route { config, ground, pieces, loop_len, legs, total_len, speed }
    }

    /// Length of the loop (m).
    pub fn loop_len(&self) -> f64 {
        self.loop_len
    }

    /// Duration of the whole drive (s).
    pub(crate) fn duration_s(&self) -> f64 {
        self.speed.duration_s()
    }

    /// Point and heading of the loop's centre line at arc length `s` (wrapped).
    fn centre(&self, s: f64) -> ([f64; 2], f64) {
        let mut s = s.rem_euclid(self.loop_len);
        for piece in &self.pieces {
            if s <= piece.len() {
                return piece.at(s);
            }
            s -= piece.len();
        }
        let last = self.pieces[self.pieces.len() - 1];
        last.at(last.len())
    }

    /// Planar position after driving `u` metres (clamped to the drive).
    fn position(&self, u: f64) -> [f64; 2] {
        let mut u = u.clamp(0.0, self.total_len);
        for (i, (leg, len)) in self.legs.iter().enumerate() {
            if u > *len && i + 1 < self.legs.len() {
                u -= len;
                continue;
            }
            let u = u.min(*len);
            return match *leg {
                Leg::Loop { s0, s1, offset0, offset1 } => {
                    let s = if s1 >= s0 { s0 + u } else { s0 - u };
                    let blend = smoothstep(u / LANE_CHANGE_M);
                    let offset = offset0 + (offset1 - offset0) * blend;
                    let (p, heading) = self.centre(s);
                    let (sh, ch) = heading.sin_cos();
                    [p[0] - offset * sh, p[1] + offset * ch]
                }
                Leg::Turn { center, radius, a0, dir } => {
                    let a = a0 + dir * u / radius;
                    let (s, c) = a.sin_cos();
                    [center[0] + radius * c, center[1] + radius * s]
                }
            };
        }
        [0.0, 0.0]
    }

    /// The pose at time `t` seconds after the start (held at the end after the drive).
    pub(crate) fn pose_at(&self, t: f64) -> Pose {
        let u = self.speed.distance(t);
        let p = self.position(u);
        let (a, b) = (self.position(u - HEADING_STEP_M), self.position(u + HEADING_STEP_M));
        let yaw = if u <= HEADING_STEP_M {
            let c = self.position(HEADING_STEP_M);
            (c[1] - p[1]).atan2(c[0] - p[0])
        } else {
            (b[1] - a[1]).atan2(b[0] - a[0])
        };
        let z = self.ground.height(p[0], p[1]) + self.config.mount_height_m;
        let slope = if self.ground.hill_m > 0.0 { self.ground.gradient(p[0], p[1]) } else { [0.0; 2] };
        Pose { t, x: p[0], y: p[1], z, yaw, slope }
    }

    /// Writes one KITTI pose line per frame, relative to `origin` (the drive's first frame).
    pub(crate) fn write_kitti(poses: &[Pose], origin: &Pose, mut out: impl Write) -> io::Result<()> {
        for p in poses {
            writeln!(out, "{}", p.kitti_line(origin))?;
        }
        Ok(())
    }
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn route() -> Route {
        Route::new(&TownConfig::default(), Ground::plane(0.0, 0.0, 0.0), RouteConfig::default())
    }

    #[test]
    fn on_hills_the_sensor_tilts_with_the_ground_and_the_poses_say_so() {
        let ground = Ground { hill_m: 3.0, hill_wavelength_m: 150.0, ..Ground::plane(0.0, 0.0, 0.0) };
        let route = Route::new(&TownConfig::default(), ground, RouteConfig::default());
        let (origin, p) = (route.pose_at(0.0), route.pose_at(17.0));
        let [f, l, u] = p.axes();
        let [gx, gy] = ground.gradient(p.x, p.y);
        assert!((u - Vec3::new(-gx, -gy, 1.0).normalize()).norm() < 1e-12, "up is the ground's normal");
        assert!(f.dot(&u).abs() < 1e-12 && l.dot(&u).abs() < 1e-12 && (f.cross(&l) - u).norm() < 1e-12);
        assert!(f.z.abs() > 0.01, "driving up or down a hill pitches the sensor: {f:?}");
        let m: Vec<f64> = p.kitti_line(&origin).split(' ').map(|v| v.parse().unwrap()).collect();
        let r = |i: usize, j: usize| m[4 * i + j];
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r(k, i) * r(k, j)).sum();
                assert!((dot - f64::from(u8::from(i == j))).abs() < 1e-5, "R is a rotation: {m:?}");
            }
        }
        let [f0, l0, u0] = origin.axes();
        let d = Vec3::new(p.x - origin.x, p.y - origin.y, p.z - origin.z);
        assert!(
            (m[3] - f0.dot(&d)).abs() < 1e-5 && (m[7] - l0.dot(&d)).abs() < 1e-5 && (m[11] - u0.dot(&d)).abs() < 1e-5
        );
    }

    #[test]
    fn drive_is_continuous_and_closed() {
        let r = route();
        // 160 x 80 m rectangle with 8 m corners.
        let want = 2.0 * (160.0 + 80.0) - 8.0 * 8.0 + 2.0 * PI * 8.0;
        assert!((r.loop_len() - want).abs() < 1e-9, "{}", r.loop_len());
        let n = (r.duration_s() * 100.0) as usize;
        let mut prev = r.pose_at(0.0);
        assert!((prev.x - 160.0).abs() < 1e-9 && (prev.y - 80.0).abs() < 1e-9 && prev.yaw.abs() < 1e-9);
        for k in 1..=n {
            let p = r.pose_at(k as f64 / 100.0);
            let step = ((p.x - prev.x).powi(2) + (p.y - prev.y).powi(2)).sqrt();
            // Speed is nominal along the loop: faster on the outside of corners.
            assert!(step < 0.1, "jump of {step} m at {k}");
            let dyaw = (p.yaw - prev.yaw + PI).rem_euclid(2.0 * PI) - PI;
            assert!(dyaw.abs() < 0.3, "yaw jump {dyaw} at {k}");
            prev = p;
        }
        // Ends at the start, facing the other way, on the reverse offset (1.5 m right of the loop: south).
        let end = r.pose_at(r.duration_s());
        assert!((end.x - 160.0).abs() < 1e-6 && (end.y - 78.5).abs() < 1e-6, "{end:?}");
        assert!((end.yaw.abs() - PI).abs() < 1e-3, "{end:?}");
        assert!((end.z - 1.73).abs() < 1e-12);
    }

    #[test]
    fn the_u_turn_is_driven_at_the_speed_its_radius_allows() {
        let r = route();
        let config = RouteConfig::default();
        let v_turn = (config.turn_lateral_accel_mps2 * 2.25f64).sqrt();
        let [_, brake, turn, accel, _] = r.speed.zones[..] else { panic!("{:?}", r.speed.zones) };
        let speed_at = |t: f64| {
            let (a, c) = (r.pose_at(t - 0.005), r.pose_at(t + 0.005));
            let yaw_rate = ((c.yaw - a.yaw + PI).rem_euclid(2.0 * PI) - PI) / 0.01;
            ((c.x - a.x).hypot(c.y - a.y) / 0.01, yaw_rate)
        };
        let mut prev = speed_at(brake.t0).0;
        assert!((prev - config.speed_mps).abs() < 0.05, "brakes from the cruising speed: {prev}");
        let (t0, t1) = (brake.t0, accel.t0 + accel.duration());
        for k in 1..((t1 - t0) / 0.01) as usize {
            let t = t0 + k as f64 * 0.01;
            let (speed, yaw_rate) = speed_at(t);
            assert!((speed - prev).abs() <= config.speed_change_mps2 * 0.01 * 1.5, "speed step at {t} s");
            if (turn.t0 + 0.05..turn.t0 + turn.duration() - 0.05).contains(&t) {
                assert!((speed - v_turn).abs() < 0.01, "{speed} m/s in the U-turn, want {v_turn}");
                assert!(speed * yaw_rate.abs() <= config.turn_lateral_accel_mps2 * 1.01, "{} m/s^2", speed * yaw_rate);
            }
            prev = speed;
        }
        assert!((prev - config.speed_mps).abs() < 0.05, "back at the cruising speed: {prev}");
    }

    #[test]
    fn the_speed_profile_covers_the_drive_once_in_order() {
        let config = RouteConfig::default();
        let profile = SpeedProfile::new(&config, 100.0, 107.0, 2.25, 200.0);
        assert_eq!(profile.zones.len(), 5);
        assert!((profile.distance(profile.duration_s()) - 200.0).abs() < 1e-9);
        assert_eq!(profile.distance(0.0), 0.0);
        let mut last = 0.0;
        for k in 0..=1000 {
            let u = profile.distance(profile.duration_s() * k as f64 / 1000.0);
            assert!(u >= last - 1e-12, "distance goes back at {k}");
            last = u;
        }
        // Cruise, braking from 8 to 2.6 m/s at 2 m/s^2 (14.3 m), the turn, accelerating, cruise.
        let v_turn = (3.0f64 * 2.25).sqrt();
        let ramp = (64.0 - v_turn * v_turn) / 4.0;
        let want = (100.0 - ramp) / 8.0 + 2.0 * (8.0 - v_turn) / 2.0 + 7.0 / v_turn + (93.0 - ramp) / 8.0;
        assert!((profile.duration_s() - want).abs() < 1e-9, "{} s, want {want}", profile.duration_s());
    }

    #[test]
    fn kitti_lines() {
        let o = Pose { t: 0.0, x: 10.0, y: 5.0, z: 1.0, yaw: FRAC_PI_2, slope: [0.0; 2] };
        assert_eq!(
            o.kitti_line(&o),
            "1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 \
             0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00"
        );
        // 2 m north of an origin facing north: 2 m forward (x) in the origin's frame.
        let p = Pose { t: 0.0, x: 10.0, y: 7.0, z: 1.0, yaw: FRAC_PI_2, slope: [0.0; 2] };
        let v: Vec<f64> = p.kitti_line(&o).split(' ').map(|s| s.parse().unwrap()).collect();
        assert!((v[3] - 2.0).abs() < 1e-9 && v[7].abs() < 1e-9);
        assert_eq!(kitti_number(-1.5e-7), "-1.500000e-07");
        assert_eq!(kitti_number(123.0), "1.230000e+02");
    }
}
