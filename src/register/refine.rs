//! Gauss-Newton refinement of (x, y, yaw) on the blurred full-resolution images (inverse compositional: the
//! Jacobian comes from the query's own gradients, so only the reference is resampled), the score (normalised
//! cross-correlation over the overlap) and the covariance (inverse Hessian scaled by the residual variance).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use super::geometry::Geometry;
use super::prepare::Prepared;
use super::Pose2;

/// Blurred intensity above which a cell counts as carrying signal (for the residual variance).
const SIGNAL: f32 = 0.005;
/// Metres of arc per radian used to make the Hessian's units comparable (yaw scaled by this radius).
const ARC_M: f64 = 10.0;
/// Largest variance reported along a direction the images do not constrain (m^2 of arc at `ARC_M`).
pub(super) const VARIANCE_CAP: f64 = 1e4;
/// Eigenvalues below this fraction of the largest are treated as unconstrained.
const RELATIVE_EIGEN_FLOOR: f64 = 1e-6;
/// Added to the covariance's diagonal: the resolution below which the images say nothing (identical images
/// leave no residual), (m^2, m^2, rad^2).
const COVARIANCE_FLOOR: [f64; 3] = [4e-4, 4e-4, 1e-6];
/// The quarter-cell iterations stop once the step is below this many tolerances.
const SPARSE_TOLERANCE: f64 = 5.0;
/// Fewer signal cells than this in the overlap give no result.
const MIN_SIGNAL_CELLS: usize = 50;

/// Refinement settings.
#[derive(Debug, Clone, Copy)]
pub(super) struct RefineParams {
    pub(crate) max_iterations: usize,
    /// Cells of the residual image per independent sample (residuals of blurred images are correlated).
    pub(crate) correlation_cells: f64,
    /// Largest step per iteration (m, rad).
    pub(crate) max_step: [f64; 2],
    /// Convergence: step below this (m, rad).
    pub(crate) tolerance: [f64; 2],
}

/// A refined pose with its score and covariance.
#[derive(Debug, Clone, Copy)]
pub(super) struct Refined {
    pub(crate) pose: Pose2,
    pub(crate) score: f64,
    pub(crate) covariance: [[f64; 3]; 3],
    /// Query data-area cells whose transform lands in the reference's data area.
    pub(crate) overlap_cells: usize,
    /// Stopped early for trailing the leader (pose and score are where it stopped; no covariance).
    pub(crate) abandoned: bool,
    /// The last step was below the tolerance.
    pub(crate) converged: bool,
}

/// Sums over the overlap at one pose.
#[derive(Default)]
struct Sums {
    h: [f64; 6],
    g: [f64; 3],
    ssr: f64,
    signal: usize,
    n: usize,
    q: f64,
    r: f64,
    qq: f64,
    rr: f64,
    qr: f64,
}

impl Sums {
    fn hessian(&self) -> Matrix3<f64> {
        let h = &self.h;
        Matrix3::new(h[0], h[1], h[2], h[1], h[3], h[4], h[2], h[4], h[5])
    }

    /// Normalised cross-correlation of query and warped reference over the overlap, or 0 when either is flat.
    fn ncc(&self) -> f64 {
        let n = self.n as f64;
        let cov = self.qr - self.q * self.r / n;
        let vq = self.qq - self.q * self.q / n;
        let vr = self.rr - self.r * self.r / n;
        if vq > 1e-12 && vr > 1e-12 {
            (cov / (vq * vr).sqrt()).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
}

/// Where residuals are taken: the data area shrunk by the blur's reach (`limit`, metres, in both frames, so
/// that the blurred crop edge is no structure), and the query rows and columns inside it (start, end).
#[derive(Debug, Clone, Copy)]
pub(super) struct DataArea {
    pub(crate) limit: [f64; 2],
    pub(crate) rows: [usize; 2],
    pub(crate) cols: [usize; 2],
}

impl DataArea {
    pub(crate) fn new(g: &Geometry, margin_m: f64) -> Self {
        let limit = [(g.extent[0] - margin_m).max(g.cell_size), (g.extent[1] - margin_m).max(g.cell_size)];
        let inside = |n: usize, axis: usize| {
            let ok = |i: usize| ((g.sensor[axis] - i as f64) * g.cell_size).abs() < limit[axis];
            let lo = (0..n).find(|&i| ok(i)).unwrap_or(n);
            let hi = (0..n).rev().find(|&i| ok(i)).map_or(lo, |i| i + 1);
            [lo, hi.max(lo)]
        };
        DataArea { limit, rows: inside(g.rows, 0), cols: inside(g.cols, 1) }
    }

    pub(crate) fn cells(&self) -> usize {
        (self.rows[1] - self.rows[0]) * (self.cols[1] - self.cols[0])
    }
}

/// Accumulate the Gauss-Newton system, residuals and correlation sums at `pose`: residual
/// e = reference(pose p) - query(p), Jacobian of query(delta p) at the identity. Per row, the transformed
/// positions are linear in the column index; sums run in f32 per row and in f64 across rows. `step` 2 takes
/// every other row and column (a quarter of the cells).
fn accumulate<const STEP: usize>(
    query: &Prepared,
    reference: &Prepared,
    g: &Geometry,
    area: &DataArea,
    pose: Pose2,
) -> Sums {
    let mut s = Sums::default();
    let (sn, cs) = pose.yaw.sin_cos();
    let cell = g.cell_size;
    let inv = (1.0 / cell) as f32;
    let cols = reference.cols;
    let (umax, vmax) = ((reference.rows - 1) as f32, (cols - 1) as f32);
    let (lim_x, lim_y) = (area.limit[0] as f32, area.limit[1] as f32);
    let (tx, ty) = (pose.x as f32, pose.y as f32);
    let (s0, s1) = (g.sensor[0] as f32, g.sensor[1] as f32);
    let arc = (1.0 / ARC_M) as f32;
    // One column to the right: y decreases by a cell, so R p moves by (sin, -cos) cell.
    let (dpx, dpy) = ((sn * cell) as f32, (-cs * cell) as f32);
    let f = &reference.value;
    let [c_lo, c_hi] = area.cols;
    for r in (area.rows[0]..area.rows[1]).step_by(STEP) {
        let x = (g.sensor[0] - r as f64) * cell;
        let y0 = (g.sensor[1] - c_lo as f64) * cell;
        let (px0, py0) = ((cs * x - sn * y0) as f32, (sn * x + cs * y0) as f32);
        let (xq, y0q) = (x as f32, y0 as f32);
        let qv = &query.value[r * query.cols + c_lo..r * query.cols + c_hi];
        let qg = &query.grad[r * query.cols + c_lo..r * query.cols + c_hi];
        let mut h = [0.0f32; 6];
        let mut gr = [0.0f32; 3];
        let mut m = [0.0f32; 6];
        let (mut signal, mut n) = (0usize, 0usize);
        for (k, (&q, qd)) in qv.iter().zip(qg).enumerate().step_by(STEP) {
            let kf = k as f32;
            let (xr, yr) = (px0 + kf * dpx + tx, py0 + kf * dpy + ty);
            if xr.abs() >= lim_x || yr.abs() >= lim_y {
                continue;
            }
            let (u, v) = (s0 - xr * inv, s1 - yr * inv);
            if !(u >= 0.0 && v >= 0.0 && u < umax && v < vmax) {
                continue;
            }
            // Non-negative, so truncation is floor.
            let (iu, iv) = (u as usize, v as usize);
            let (a, b) = (u - iu as f32, v - iv as f32);
            let i = iu * cols + iv;
            let top = f[i] + b * (f[i + 1] - f[i]);
            let bottom = f[i + cols] + b * (f[i + cols + 1] - f[i + cols]);
            let rv = top + a * (bottom - top);
            let e = rv - q;
            // Query gradient in (x, y) (rows grow with -x, columns with -y); d p / d yaw = (-y, x). Where the
            // blurred query is flat (most empty cells) the Jacobian is zero.
            if qd[0] != 0.0 || qd[1] != 0.0 {
                let (gx, gy) = (-qd[0] * inv, -qd[1] * inv);
                let y = y0q - kf * cell as f32;
                let j = [gx, gy, (gy * xq - gx * y) * arc];
                h[0] += j[0] * j[0];
                h[1] += j[0] * j[1];
                h[2] += j[0] * j[2];
                h[3] += j[1] * j[1];
                h[4] += j[1] * j[2];
                h[5] += j[2] * j[2];
                for (o, jj) in gr.iter_mut().zip(j) {
                    *o += jj * e;
                }
            }
            m[0] += e * e;
            m[1] += q;
            m[2] += rv;
            m[3] += q * q;
            m[4] += rv * rv;
            m[5] += q * rv;
            signal += usize::from(q > SIGNAL || rv > SIGNAL);
            n += 1;
        }
        for (o, v) in s.h.iter_mut().zip(h) {
            *o += v as f64;
        }
        for (o, v) in s.g.iter_mut().zip(gr) {
            *o += v as f64;
        }
        s.ssr += m[0] as f64;
        s.q += m[1] as f64;
        s.r += m[2] as f64;
        s.qq += m[3] as f64;
        s.rr += m[4] as f64;
        s.qr += m[5] as f64;
        s.signal += signal;
        s.n += n;
    }
    s
}

/// Eigen-decomposition of the (yaw-scaled) Hessian with unconstrained directions marked by `None`.
fn inverse_eigen(h: &Matrix3<f64>) -> Option<(Matrix3<f64>, [Option<f64>; 3])> {
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::new(*h);
    let max = eig.eigenvalues.max();
    if max <= 0.0 {
        return Some((eig.eigenvectors, [None; 3]));
    }
    let inv = eig.eigenvalues.map(|l| (l > max * RELATIVE_EIGEN_FLOOR).then(|| 1.0 / l));
    Some((eig.eigenvectors, [inv[0], inv[1], inv[2]]))
}

/// Covariance of the pose from the Hessian's eigen-decomposition: the step lives in the query's frame, so
/// its translation part is rotated by the pose's yaw.
fn covariance(vecs: &Matrix3<f64>, inv: &[Option<f64>; 3], sigma2: f64, yaw: f64) -> [[f64; 3]; 3] {
    let mut cov = Matrix3::zeros();
    for (k, il) in inv.iter().enumerate() {
        let var = il.map_or(VARIANCE_CAP, |il| (sigma2 * il).min(VARIANCE_CAP));
        let v = vecs.column(k);
        cov += v * v.transpose() * var;
    }
    let (s, c) = yaw.sin_cos();
    let a = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0 / ARC_M);
    let cov = a * cov * a.transpose();
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, o) in row.iter_mut().enumerate() {
            *o = cov[(i, j)];
        }
        row[i] += COVARIANCE_FLOOR[i];
    }
    out
}

/// Refine `start`; `None` when the overlap carries too little signal or the numbers break down. Stops early,
/// with `abandoned` set, once the score falls below `abandon_below`.
pub(super) fn refine(
    query: &Prepared,
    reference: &Prepared,
    g: &Geometry,
    area: &DataArea,
    start: Pose2,
    params: &RefineParams,
    abandon_below: f64,
) -> Option<Refined> {
    let mut pose = start;
    let iterations = params.max_iterations.max(1);
    // Iterate on a quarter of the cells until the step is small, then on all of them for the final pose,
    // score and covariance.
    let mut sparse = true;
    for iteration in 0..iterations {
        let last = iteration + 1 == iterations;
        let s = if sparse {
            accumulate::<2>(query, reference, g, area, pose)
        } else {
            accumulate::<1>(query, reference, g, area, pose)
        };
        if s.signal < MIN_SIGNAL_CELLS / if sparse { 4 } else { 1 } {
            return None;
        }
        let score = s.ncc();
        if score < abandon_below {
            let covariance = [[0.0; 3]; 3];
            return Some(Refined { pose, score, covariance, overlap_cells: s.n, abandoned: true, converged: false });
        }
        let (vecs, inv) = inverse_eigen(&s.hessian())?;
        // Pseudo-inverse step: nothing moves along unconstrained directions.
        let gv = Vector3::new(s.g[0], s.g[1], s.g[2]);
        let mut step = Vector3::zeros();
        for (k, il) in inv.iter().enumerate() {
            if let Some(il) = il {
                let v = vecs.column(k);
                step += v * (v.dot(&gv) * il);
            }
        }
        step[2] /= ARC_M;
        let scale = (step[0].hypot(step[1]) / params.max_step[0]).max(step[2].abs() / params.max_step[1]).max(1.0);
        step /= scale;
        let small = |tol: [f64; 2], k: f64| step[0].hypot(step[1]) < tol[0] * k && step[2].abs() < tol[1] * k;
        if sparse {
            if small(params.tolerance, SPARSE_TOLERANCE) || iteration + 2 >= iterations {
                sparse = false;
            }
        } else if small(params.tolerance, 1.0) || last {
            let sigma2 = s.ssr / (s.signal as f64 - 3.0).max(1.0) * params.correlation_cells;
            let covariance = covariance(&vecs, &inv, sigma2, pose.yaw);
            let ok = score.is_finite() && covariance.iter().flatten().all(|v| v.is_finite());
            let converged = small(params.tolerance, 1.0);
            return ok.then_some(Refined { pose, score, covariance, overlap_cells: s.n, abandoned: false, converged });
        }
        // Inverse compositional update: the query moved by the step, so the pose takes its inverse.
        pose = pose.compose(&Pose2::new(step[0], step[1], step[2]).inverse());
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.yaw.is_finite()) {
            return None;
        }
    }
    None
}
