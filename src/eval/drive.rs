//! Metrics of a tracked drive: KITTI's relative drift of the odometry alone, and quantiles.

use crate::register::{wrap_angle, Pose2};

/// Segment lengths of KITTI's odometry benchmark (m).
pub(crate) const DRIFT_LENGTHS_M: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];

/// KITTI's relative error of odometry over path segments of [`DRIFT_LENGTHS_M`], in the plane: for
/// start frames every 10 frames and each length, the pose error of the odometry's relative motion
/// against the truth's over the first stretch at least that long, translation as a share of the length
/// and yaw per metre, averaged over every pair. `odom[i]` is `None` where there is no odometry; a
/// pair counts only when both ends lie in one segment (`odom[i].0`, the segment number).
/// Returns (translation %, yaw degrees per 100 m, pairs).
pub(crate) fn relative_drift(truth: &[Pose2], odom: &[Option<(u32, Pose2)>]) -> (f64, f64, usize) {
    let mut path = Vec::with_capacity(truth.len());
    let mut d = 0.0;
    for (i, p) in truth.iter().enumerate() {
        if i > 0 {
            d += (p.x - truth[i - 1].x).hypot(p.y - truth[i - 1].y);
        }
        path.push(d);
    }
    let (mut t_sum, mut r_sum, mut pairs) = (0.0, 0.0, 0usize);
    for first in (0..truth.len()).step_by(10) {
        let Some((segment, start)) = odom[first] else { continue };
        for len in DRIFT_LENGTHS_M {
            let Some(last) = (first..truth.len()).find(|&j| path[j] > path[first] + len) else { break };
            let Some((seg_last, end)) = odom[last] else { continue };
            if seg_last != segment {
                continue;
            }
            let truth_delta = truth[first].inverse().compose(&truth[last]);
            let odom_delta = start.inverse().compose(&end);
            let error = odom_delta.inverse().compose(&truth_delta);
            t_sum += error.x.hypot(error.y) / len;
            r_sum += wrap_angle(error.yaw).abs() / len;
            pairs += 1;
        }
    }
    if pairs == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    (100.0 * t_sum / pairs as f64, (r_sum / pairs as f64).to_degrees() * 100.0, pairs)
}

/// The `p` quantile (nearest rank) of `values`; NaN when empty.
pub(crate) fn quantile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drift_of_perfect_and_scaled_odometry() {
        let truth: Vec<Pose2> = (0..2000).map(|i| Pose2::new(i as f64 * 0.5, 0.0, 0.0)).collect();
        let exact: Vec<_> = truth.iter().map(|p| Some((0, *p))).collect();
        let (t, r, pairs) = relative_drift(&truth, &exact);
        assert!(t.abs() < 1e-9 && r.abs() < 1e-9 && pairs > 100);
        // 1% too long, and a segment break: pairs across it are left out.
        let mut scaled: Vec<_> = truth.iter().map(|p| Some((0, Pose2::new(p.x * 1.01, 0.0, 0.0)))).collect();
        for s in scaled.iter_mut().skip(1000) {
            *s = s.map(|(_, p)| (1, p));
        }
        let (t, _, fewer) = relative_drift(&truth, &scaled);
        assert!((t - 1.0).abs() < 0.01, "{t}");
        assert!(fewer < pairs);
        assert!(relative_drift(&truth[..10], &exact[..10]).0.is_nan());
    }
}
