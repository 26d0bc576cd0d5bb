//! The ground under the sensor, estimated from a scan: a plane through the lowest return of each
//! cell of a coarse grid around the sensor, fitted by iteratively reweighted least squares (a
//! Tukey weight), so walls, cars and vegetation above the ground do not tilt it. It gives the
//! sensor's height above the ground and its tilt, whatever the mounting.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// Side of a grid cell (m).
const CELL_M: f32 = 2.0;
/// The grid covers |x|, |y| below this (m).
const REACH_M: f32 = 30.0;
/// Cells closer than this to the sensor are skipped (the vehicle itself, m).
const MIN_RANGE_M: f32 = 2.0;
/// Fewest cells a plane may rest on.
const MIN_CELLS: usize = 12;
/// Tukey's constant on the residuals (m): lowest points farther from the plane count for nothing.
const TUKEY_M: f64 = 0.3;
/// Reweighting rounds.
const ROUNDS: usize = 8;

/// The ground plane in the sensor frame: points `p` on it satisfy `normal . p + height = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GroundPlane {
    /// Unit normal, pointing up (positive z component).
    pub(crate) normal: Vector3<f64>,
    /// Height of the sensor above the plane (m).
    pub(crate) height_m: f64,
    /// Cells whose lowest return lies within Tukey's constant of the plane.
    pub(crate) support: usize,
}

impl GroundPlane {
    /// The plane of a level sensor `height_m` above flat ground.
    pub(crate) fn level(height_m: f64) -> Self {
        GroundPlane { normal: Vector3::z(), height_m, support: 0 }
    }

    /// Height of point `p` (sensor frame) above the plane (m).
    pub(crate) fn height_of(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) + self.height_m
    }

    /// The sensor's tilt: the angle between its z axis and the plane's normal (rad).
    pub(crate) fn tilt_rad(&self) -> f64 {
        self.normal.z.clamp(-1.0, 1.0).acos()
    }

    /// The rotation that makes the plane horizontal (the normal becomes +z), turning about a
    /// horizontal axis only.
    pub(crate) fn leveling(&self) -> Rotation3<f64> {
        Rotation3::rotation_between(&self.normal, &Vector3::z()).unwrap_or_else(Rotation3::identity)
    }
}

/// The lowest return per cell, reused between scans.
#[derive(Debug, Clone)]
pub(crate) struct GroundEstimator {
    lowest: Vec<[f32; 3]>,
    cells: usize,
}

impl Default for GroundEstimator {
    fn default() -> Self {
        let cells = (2.0 * REACH_M / CELL_M).ceil() as usize;
        GroundEstimator { lowest: vec![[0.0, 0.0, f32::INFINITY]; cells * cells], cells }
    }
}

impl GroundEstimator {
    /// The ground plane under the sensor, or `None` when too few cells agree on one. `points`
    /// gives each return's position in the sensor frame.
    pub(crate) fn estimate(&mut self, points: impl Iterator<Item = [f32; 3]>) -> Option<GroundPlane> {
        self.lowest.fill([0.0, 0.0, f32::INFINITY]);
        let n = self.cells;
        for [x, y, z] in points {
            if !(x.is_finite() && y.is_finite() && z.is_finite()) || x.hypot(y) < MIN_RANGE_M {
                continue;
            }
            let (u, v) = ((x + REACH_M) / CELL_M, (y + REACH_M) / CELL_M);
            if !(u >= 0.0 && v >= 0.0 && (u as usize) < n && (v as usize) < n) {
                continue;
            }
            let cell = &mut self.lowest[u as usize * n + v as usize];
            if z < cell[2] {
                *cell = [x, y, z];
            }
        }
        let lowest = || self.lowest.iter().filter(|c| c[2].is_finite()).map(|c| Vector3::new(c[0], c[1], c[2]).cast());
        if lowest().count() < MIN_CELLS {
            return None;
        }
        // Start level at the median height of the lowest points, then reweight.
        let mut plane = GroundPlane::level(-median_z(lowest()));
        let mut support = 0;
        for _ in 0..ROUNDS {
            let mut m = Matrix3::zeros();
            let mut b = Vector3::zeros();
            support = 0;
            // Fit z = a x + b y + c, weighted by Tukey on the current plane's residuals.
            for p in lowest() {
                let r = plane.height_of(&p);
                let u = r / TUKEY_M;
                if u.abs() >= 1.0 {
                    continue;
                }
                support += 1;
                let w = (1.0 - u * u).powi(2);
                let row = Vector3::new(p.x, p.y, 1.0);
                m += row * row.transpose() * w;
                b += row * (p.z * w);
            }
            if support < MIN_CELLS {
                return None;
            }
            let abc = m.cholesky()?.solve(&b);
            let normal = Vector3::new(-abc.x, -abc.y, 1.0);
            let norm = normal.norm();
            plane = GroundPlane { normal: normal / norm, height_m: -abc.z / norm, support };
        }
        plane.support = support;
        Some(plane)
    }
}

fn median_z(points: impl Iterator<Item = Vector3<f64>>) -> f64 {
    let mut z: heapless::Vec<f64, 1024> = heapless::Vec::new();
    for p in points {
        if z.push(p.z).is_err() {
            break;
        }
    }
    z.sort_unstable_by(f64::total_cmp);
    z.get(z.len() / 2).copied().unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Returns of a flat ground `height` below a sensor pitched by `pitch` (rad), with a wall and
    /// a box standing on it.
    fn scene(height: f64, pitch: f64) -> Vec<[f32; 3]> {
        let tilt = Rotation3::from_euler_angles(0.0, pitch, 0.0).inverse();
        let mut pts = Vec::new();
        for i in -25..25 {
            for j in -25..25 {
                let (x, y) = (i as f64 * 1.1 + 0.3, j as f64 * 1.1 + 0.2);
                pts.push(Vector3::new(x, y, -height));
                if (10.0..12.0).contains(&x) {
                    for h in 0..10 {
                        pts.push(Vector3::new(x, y, -height + 0.3 * h as f64));
                    }
                }
                if (-8.0..-4.0).contains(&x) && (3.0..6.0).contains(&y) {
                    pts.push(Vector3::new(x, y, -height + 1.2));
                }
            }
        }
        pts.iter().map(|p| (tilt * p).cast::<f32>().into()).collect()
    }

    #[test]
    fn finds_the_height_and_tilt_of_any_mounting() {
        for (height, pitch_deg) in [(0.5, 0.0), (1.73, 2.0), (3.0, -8.0), (10.0, 15.0)] {
            let pts = scene(height, f64::to_radians(pitch_deg));
            let plane = GroundEstimator::default().estimate(pts.into_iter()).expect("a plane");
            assert!((plane.height_m - height).abs() < 0.02, "{height} m: {plane:?}");
            assert!((plane.tilt_rad().to_degrees() - pitch_deg.abs()).abs() < 0.2, "{pitch_deg} deg: {plane:?}");
            let level = plane.leveling() * plane.normal;
            assert!((level - Vector3::z()).norm() < 1e-9);
        }
    }

    #[test]
    fn no_plane_without_ground() {
        let pts = (0..100).map(|i| [i as f32 * 0.1 + 3.0, 0.0, 1.0]);
        assert_eq!(GroundEstimator::default().estimate(pts), None);
    }
}
