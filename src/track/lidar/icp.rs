//! Point-to-point ICP of a scan against the local map: Gauss-Newton on SE(3) with a Geman-McClure
//! kernel, the nearest map point within the correspondence distance as each point's partner.

use nalgebra::{Isometry3, Matrix3x6, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

use super::helper::Helper;
use super::voxel::VoxelMap;

/// The settings of one alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct IcpSettings {
    /// Correspondences farther apart than this are ignored (m).
    pub(crate) max_distance_m: f64,
    /// Scale of the Geman-McClure kernel (m).
    pub(crate) kernel_m: f64,
    /// Iterations at most.
    pub(crate) max_iterations: usize,
    /// Stop when the update is smaller than this (norm of the 6-vector, m and rad).
    pub(crate) convergence: f64,
}

/// A converged alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Aligned {
    /// The scan's pose in the map's frame.
    pub(crate) pose: Isometry3<f64>,
    /// Points with a partner at the last iteration.
    pub(crate) inliers: usize,
    /// Covariance of the planar position (m^2): the Gauss-Newton information's inverse scaled by
    /// the weighted residuals' variance, x and y of the map frame.
    pub(crate) position_variance: [f64; 2],
    /// Iterations run.
    pub(crate) iterations: usize,
}

/// Why an alignment gave no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub(crate) enum IcpFailure {
    /// Too few points found a partner in the map.
    #[error("{0} correspondences")]
    TooFewCorrespondences(usize),
    /// The geometry does not constrain all six degrees of freedom.
    #[error("degenerate geometry")]
    Degenerate,
}

/// Fewest correspondences an alignment may rest on.
pub(crate) const MIN_CORRESPONDENCES: usize = 30;

/// Align `source` (sensor frame) to `map`, starting from `guess`; with `helper`, the second half
/// of each iteration's correspondence search runs on its thread (the same sums, in another order).
pub(crate) fn align(
    source: &[Point3<f32>],
    map: &VoxelMap,
    guess: Isometry3<f64>,
    settings: &IcpSettings,
    helper: Option<&Helper>,
) -> Result<Aligned, IcpFailure> {
    let (mine, theirs) = match helper {
        Some(h) if source.len() >= Helper::MIN_POINTS && source.len() - source.len() / 2 <= h.capacity() => {
            source.split_at(source.len() / 2)
        }
        _ => (source, &source[source.len()..]),
    };
    let helper = helper.filter(|_| !theirs.is_empty());
    if let Some(h) = helper {
        h.load(theirs);
    }
    let mut pose = guess;
    for iteration in 1..=settings.max_iterations.max(1) {
        if let Some(h) = helper {
            h.begin(&pose, settings);
        }
        let mut system = System::of(mine, map, &pose, settings);
        if let Some(h) = helper {
            system.add(&h.finish().unwrap_or_else(|| System::of(theirs, map, &pose, settings)));
        }
        if system.count < MIN_CORRESPONDENCES {
            return Err(IcpFailure::TooFewCorrespondences(system.count));
        }
        let step = system.solve().ok_or(IcpFailure::Degenerate)?;
        let update = Isometry3::from_parts(
            Translation3::from(Vector3::new(step[0], step[1], step[2])),
            UnitQuaternion::from_scaled_axis(Vector3::new(step[3], step[4], step[5])),
        );
        pose = update * pose;
        if step.norm() < settings.convergence || iteration == settings.max_iterations.max(1) {
            return Ok(Aligned {
                pose,
                inliers: system.count,
                position_variance: system.position_variance(),
                iterations: iteration,
            });
        }
    }
    Err(IcpFailure::Degenerate)
}

/// The normal equations of one iteration.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct System {
    jtj: Matrix6<f64>,
    pub(super) jtr: Vector6<f64>,
    weighted_r2: f64,
    /// Points with a partner.
    pub(super) count: usize,
}

impl System {
    /// The sums of `points` at `pose`: each point's nearest map point within the correspondence
    /// distance as its partner, weighted by the Geman-McClure kernel.
    pub(crate) fn of(points: &[Point3<f32>], map: &VoxelMap, pose: &Isometry3<f64>, settings: &IcpSettings) -> Self {
        let mut system = System::default();
        let k = settings.kernel_m;
        for p in points {
            let q = pose * p.cast::<f64>();
            let Some((m, _)) = map.nearest(&q, settings.max_distance_m) else { continue };
            let r = q.coords - Vector3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
            let r2 = r.norm_squared();
            let w = k * k / ((k + r2) * (k + r2));
            let s = q.coords;
            #[rustfmt::skip]
            let j = Matrix3x6::new(
                1.0, 0.0, 0.0, 0.0, s.z, -s.y,
                0.0, 1.0, 0.0, -s.z, 0.0, s.x,
                0.0, 0.0, 1.0, s.y, -s.x, 0.0,
            );
            system.jtj += j.transpose() * j * w;
            system.jtr += j.transpose() * r * w;
            system.weighted_r2 += w * r2;
            system.count += 1;
        }
        system
    }

    /// Add the sums of another part of the points.
    fn add(&mut self, other: &System) {
        self.jtj += other.jtj;
        self.jtr += other.jtr;
        self.weighted_r2 += other.weighted_r2;
        self.count += other.count;
    }

    /// The Gauss-Newton step, or `None` when the information is singular.
    fn solve(&self) -> Option<Vector6<f64>> {
        let chol = self.jtj.cholesky()?;
        let step = -chol.solve(&self.jtr);
        step.iter().all(|v| v.is_finite()).then_some(step)
    }

    /// Variance of x and y: the information's inverse times the weighted residuals' variance
    /// (three per correspondence, six parameters).
    fn position_variance(&self) -> [f64; 2] {
        let Some(inverse) = self.jtj.try_inverse() else { return [f64::INFINITY; 2] };
        let sigma2 = self.weighted_r2 / (3 * self.count).saturating_sub(6).max(1) as f64;
        [inverse[(0, 0)] * sigma2, inverse[(1, 1)] * sigma2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box room's walls and floor, sampled every 0.1 m.
    fn room() -> Vec<Point3<f32>> {
        let mut pts = Vec::new();
        for i in 0..200 {
            let a = i as f32 * 0.1 - 10.0;
            for h in 0..20 {
                let z = h as f32 * 0.1 - 1.0;
                pts.push(Point3::new(a, 8.0, z));
                pts.push(Point3::new(a, -6.0, z));
                pts.push(Point3::new(12.0, a * 0.7, z));
                pts.push(Point3::new(-9.0, a * 0.7, z));
            }
            for j in 0..20 {
                pts.push(Point3::new(a, j as f32 * 0.5 - 5.0, -1.5));
            }
        }
        pts
    }

    #[test]
    fn recovers_a_known_motion_from_a_nearby_guess() {
        let pts = room();
        let mut map = VoxelMap::new(0.5, 100.0, 20_000);
        map.update(pts.iter().copied(), &Isometry3::identity());
        let truth = Isometry3::new(Vector3::new(0.6, -0.3, 0.05), Vector3::new(0.0, 0.01, 0.08));
        let scan: Vec<Point3<f32>> =
            pts.iter().step_by(7).map(|p| (truth.inverse() * p.cast::<f64>()).cast()).collect();
        let settings = IcpSettings { max_distance_m: 1.5, kernel_m: 0.5, max_iterations: 100, convergence: 1e-5 };
        let aligned = align(&scan, &map, Isometry3::identity(), &settings, None).expect("aligned");
        let error = aligned.pose.inverse() * truth;
        assert!(error.translation.vector.norm() < 0.02, "{error:?}");
        assert!(error.rotation.angle() < 0.2f64.to_radians(), "{error:?}");
        assert!(aligned.inliers > scan.len() / 2);
        assert!(aligned.position_variance.iter().all(|v| v.is_finite() && *v > 0.0));
    }

    #[test]
    fn an_empty_map_gives_no_pose() {
        let map = VoxelMap::new(0.5, 100.0, 16);
        let settings = IcpSettings { max_distance_m: 1.5, kernel_m: 0.5, max_iterations: 10, convergence: 1e-5 };
        let r = align(&room(), &map, Isometry3::identity(), &settings, None);
        assert_eq!(r, Err(IcpFailure::TooFewCorrespondences(0)));
    }
}
