//! Motion compensation of a spinning LiDAR's image: a scan's points are measured over one sweep while
//! the sensor moves, so a BEV image made from the raw points is skewed (by the distance travelled over
//! the sweep, up to 1 m at 10 m/s across the sweep's seam). With the sweep's timing and the sensor's
//! velocity, each cell is moved to where it lies in the sensor frame at mid-sweep.

use std::f64::consts::TAU;

use super::geometry::Geometry;

/// When each azimuth of a scan was measured: one sweep of `period_s`, starting at `start_rad` (sensor
/// frame, counter-clockwise from forward) and turning clockwise or counter-clockwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sweep {
    /// Duration of one sweep (s).
    pub(crate) period_s: f64,
    /// Azimuth the sweep starts and ends at (rad, counter-clockwise from x).
    pub(crate) start_rad: f64,
    /// The sensor turns clockwise seen from above (azimuth decreasing), as Velodynes do.
    pub(crate) clockwise: bool,
}

impl Sweep {
    /// The KITTI odometry scans (HDL-64E at 10 Hz): each starts and ends at the rear and turns
    /// clockwise, so the front is measured at mid-sweep (the time stamp KISS-ICP gives a KITTI point,
    /// 0.5 (1 - atan2(y, x) / pi) of the sweep).
    pub(crate) fn kitti() -> Self {
        Sweep { period_s: 0.1, start_rad: std::f64::consts::PI, clockwise: true }
    }

    /// Time (s) after mid-sweep at which azimuth `azimuth` (rad) was measured, in [-period/2, period/2).
    pub(crate) fn time_from_middle(&self, azimuth: f64) -> f64 {
        let turned = if self.clockwise { self.start_rad - azimuth } else { azimuth - self.start_rad };
        (turned.rem_euclid(TAU) / TAU - 0.5) * self.period_s
    }

    /// True when the numbers can be used (a zero period means no compensation).
    pub(crate) fn is_usable(&self) -> bool {
        self.period_s.is_finite() && self.period_s >= 0.0 && self.start_rad.is_finite()
    }
}

/// Splat `src` (`grid`'s cells, row-major) into `dst` bilinearly at each cell's position at mid-sweep:
/// a point measured `t` after mid-sweep, with the sensor moving at `velocity` (forward, left m/s; yaw
/// rate rad/s, sensor frame), lies at `R(w t) p + v t` in the mid-sweep frame.
pub(super) fn deskew(src: &[f32], grid: &Geometry, sweep: &Sweep, velocity: [f64; 3], dst: &mut [f32]) {
    dst.fill(0.0);
    let (rows, cols) = (grid.rows, grid.cols);
    for r in 0..rows {
        for c in 0..cols {
            let value = src[r * cols + c];
            if value == 0.0 {
                continue;
            }
            let [x, y] = grid.metric(r as f64, c as f64);
            let t = sweep.time_from_middle(y.atan2(x));
            let (s, co) = (velocity[2] * t).sin_cos();
            let [u, v] = grid.pixel(co * x - s * y + velocity[0] * t, s * x + co * y + velocity[1] * t);
            splat(dst, rows, cols, u, v, value);
        }
    }
}

fn splat(dst: &mut [f32], rows: usize, cols: usize, u: f64, v: f64, value: f32) {
    let (fu, fv) = (u.floor(), v.floor());
    let (a, b) = ((u - fu) as f32, (v - fv) as f32);
    for (du, wu) in [(0.0, 1.0 - a), (1.0, a)] {
        for (dv, wv) in [(0.0, 1.0 - b), (1.0, b)] {
            let (i, j) = (fu + du, fv + dv);
            if i >= 0.0 && j >= 0.0 && i < rows as f64 && j < cols as f64 {
                dst[i as usize * cols + j as usize] += value * wu * wv;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_sweep_measures_the_front_at_mid_sweep() {
        let s = Sweep::kitti();
        assert!(s.time_from_middle(0.0).abs() < 1e-12);
        // Clockwise from the rear: the left (+90 degrees) a quarter sweep before the middle, the right after.
        assert!((s.time_from_middle(std::f64::consts::FRAC_PI_2) + 0.025).abs() < 1e-12);
        assert!((s.time_from_middle(-std::f64::consts::FRAC_PI_2) - 0.025).abs() < 1e-12);
        let ccw = Sweep { clockwise: false, ..s };
        assert!((ccw.time_from_middle(std::f64::consts::FRAC_PI_2) - 0.025).abs() < 1e-12);
    }

    #[test]
    fn moving_forward_shifts_the_left_back_and_the_right_forward() {
        // Driving forward at 10 m/s: a cell on the left was measured 25 ms before mid-sweep, from 0.25 m
        // further back, so in the mid-sweep frame it lies 0.25 m behind where the sensor saw it; one on the
        // right (25 ms after) 0.25 m ahead.
        let g = Geometry::from_bev_params(&crate::bev::BevParams::default());
        let (rows, cols) = (g.rows, g.cols);
        let mut src = vec![0.0f32; rows * cols];
        let [lr, lc] = g.pixel(0.2, 10.2);
        let [rr, rc] = g.pixel(0.2, -9.8);
        src[lr.round() as usize * cols + lc.round() as usize] = 1.0;
        src[rr.round() as usize * cols + rc.round() as usize] = 1.0;
        let mut dst = vec![0.0f32; rows * cols];
        deskew(&src, &g, &Sweep::kitti(), [10.0, 0.0, 0.0], &mut dst);
        let centroid = |side: f64| {
            let (mut m, mut sx) = (0.0, 0.0);
            for r in 0..rows {
                for c in 0..cols {
                    let [x, y] = g.metric(r as f64, c as f64);
                    if y * side > 0.0 {
                        m += dst[r * cols + c] as f64;
                        sx += dst[r * cols + c] as f64 * x;
                    }
                }
            }
            (m, sx / m)
        };
        let (ml, xl) = centroid(1.0);
        let (mr, xr) = centroid(-1.0);
        assert!((ml - 1.0).abs() < 1e-5 && (mr - 1.0).abs() < 1e-5, "mass {ml} {mr}");
        // atan2(10.2, 0.2) is slightly less than 90 degrees: t = -0.025 + a little.
        let t = Sweep::kitti().time_from_middle(10.2f64.atan2(0.2));
        assert!((xl - (0.2 + 10.0 * t)).abs() < 1e-4, "left {xl}");
        assert!(xl < 0.0 && xr > 0.4, "left {xl}, right {xr}");
    }
}
