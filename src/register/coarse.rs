//! Correlative search on the coarse levels: every yaw of the window times every whole-cell shift, scored as
//! the sum over the query's occupied cells of weight times the reference's blurred coarse grid.

use super::prepare::{Level, Point, LANES};
use super::Pose2;

/// A search hypothesis and its correlation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Candidate {
    pub(crate) pose: Pose2,
    pub(crate) score: f32,
}

/// Shifts [`best_shift`] returns per yaw.
pub(super) const SHIFT_PEAKS: usize = 3;

/// Translations a search may return (metres): `lo[k] <= t[k] <= hi[k]`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Bounds {
    pub(crate) lo: [f64; 2],
    pub(crate) hi: [f64; 2],
}

impl Bounds {
    /// Shifts along one axis (in cells of `cell`, within +-radius) whose translation `centre - d cell` lies in
    /// the bounds; the nearest end when none does.
    fn shifts(&self, axis: usize, centre: f64, cell: f64, radius: usize) -> (usize, usize) {
        let r = radius as f64;
        let lo = ((centre - self.hi[axis]) / cell - 1e-9).ceil().clamp(-r, r);
        let hi = ((centre - self.lo[axis]) / cell + 1e-9).floor().clamp(-r, r);
        let (lo, hi) = if lo <= hi {
            (lo, hi)
        } else if hi < -r + 0.5 {
            (hi, hi)
        } else {
            (lo, lo)
        };
        ((lo + r) as usize, (hi + r) as usize)
    }
}

/// Score every shift of `radius` cells around `centre` (metres) at `yaw`; returns the [`SHIFT_PEAKS`] best
/// shifts within `bounds`, best first (score -inf past the last): along a street the right shift can score
/// below its neighbours. `acc` holds at least (2 radius + 1)^2 values.
pub(super) fn best_shift(
    points: &[Point],
    level: &Level,
    yaw: f64,
    centre: [f64; 2],
    radius: usize,
    bounds: &Bounds,
    acc: &mut [f32],
) -> [Candidate; SHIFT_PEAKS] {
    let n = 2 * radius + 1;
    let acc = &mut acc[..n * n];
    acc.fill(0.0);
    // Shift windows up to LANES wide accumulate in fixed-width rows the compiler vectorises.
    let mut lanes = [[0.0f32; LANES]; LANES];
    let (s, c) = yaw.sin_cos();
    let inv = 1.0 / level.cell;
    // Pixel position of a rotated, translated point: sensor - (R p + centre) / cell, linear in p.
    let (u0, v0) = (level.sensor[0] - centre[0] * inv, level.sensor[1] - centre[1] * inv);
    let (cu, su) = ((c * inv) as f32, (s * inv) as f32);
    let stride = level.stride();
    let prows = (level.rows + 2 * level.pad) as isize;
    let pcols = stride as isize;
    let r = radius as isize;
    let (u0, v0) = (u0 as f32, v0 as f32);
    // Rounded as floor(. + 0.5) after the pad is added; negative positions are outside anyway.
    let (u0, v0) = (u0 + level.pad as f32 + 0.5, v0 + level.pad as f32 + 0.5);
    for p in points {
        let (uf, vf) = (u0 - (cu * p.x - su * p.y), v0 - (su * p.x + cu * p.y));
        if uf < 0.0 || vf < 0.0 {
            continue;
        }
        let (u, v) = (uf as isize, vf as isize);
        if u < r || v < r || u + r >= prows || v + r >= pcols {
            continue;
        }
        let base = (u - r) as usize * stride + (v - r) as usize;
        if n <= 4 {
            add_rows::<4>(&mut lanes[..n], &level.grid[base..], stride, p.w);
        } else if n <= 8 {
            add_rows::<8>(&mut lanes[..n], &level.grid[base..], stride, p.w);
        } else if n <= 12 {
            add_rows::<12>(&mut lanes[..n], &level.grid[base..], stride, p.w);
        } else if n <= LANES {
            add_rows::<LANES>(&mut lanes[..n], &level.grid[base..], stride, p.w);
        } else {
            for (du, out) in acc.chunks_exact_mut(n).enumerate() {
                for (o, g) in out.iter_mut().zip(&level.grid[base + du * stride..base + du * stride + n]) {
                    *o += p.w * g;
                }
            }
        }
    }
    if n <= LANES {
        for (out, lane) in acc.chunks_exact_mut(n).zip(lanes.iter()) {
            out.copy_from_slice(&lane[..n]);
        }
    }
    let (u_lo, u_hi) = bounds.shifts(0, centre[0], level.cell, radius);
    let (v_lo, v_hi) = bounds.shifts(1, centre[1], level.cell, radius);
    // Pixel offset (du - radius, dv - radius) is a metric shift of -offset * cell.
    let candidate = |i: usize| {
        let du = (i / n) as f64 - radius as f64;
        let dv = (i % n) as f64 - radius as f64;
        Candidate { pose: Pose2 { x: centre[0] - du * level.cell, y: centre[1] - dv * level.cell, yaw }, score: acc[i] }
    };
    let mut picked = [usize::MAX; SHIFT_PEAKS];
    let mut out = [Candidate { score: f32::NEG_INFINITY, ..Candidate::default() }; SHIFT_PEAKS];
    for k in 0..SHIFT_PEAKS {
        let mut best: Option<usize> = None;
        for du in u_lo..=u_hi {
            for dv in v_lo..=v_hi {
                let i = du * n + dv;
                if !picked[..k].contains(&i) && best.is_none_or(|b| acc[i] > acc[b]) {
                    best = Some(i);
                }
            }
        }
        let Some(b) = best else { break };
        picked[k] = b;
        out[k] = candidate(b);
    }
    out
}

/// `rows[du][..W] += w * grid[du * stride..][..W]` for each row of the window (lanes past the window's width are
/// computed and ignored; the grid has [`LANES`] spare values at its end).
#[inline(always)]
fn add_rows<const W: usize>(rows: &mut [[f32; LANES]], grid: &[f32], stride: usize, w: f32) {
    for (du, row) in rows.iter_mut().enumerate() {
        let g: &[f32; W] = grid[du * stride..du * stride + W].try_into().expect("window inside the grid");
        for k in 0..W {
            row[k] += w * g[k];
        }
    }
}

/// Indices of the local maxima of `scores` over yaw (circular when `circular`), written to `peaks`.
pub(super) fn yaw_peaks(scores: &[Candidate], circular: bool, peaks: &mut Vec<usize>) {
    peaks.clear();
    let n = scores.len();
    for i in 0..n {
        let s = scores[i].score;
        let prev = if i > 0 { Some(i - 1) } else { circular.then(|| n - 1) };
        let next = if i + 1 < n { Some(i + 1) } else { circular.then_some(0) };
        // Ties go to the lower index so plateaus give one peak.
        let left_ok = prev.is_none_or(|j| j == i || s > scores[j].score);
        let right_ok = next.is_none_or(|j| j == i || s >= scores[j].score);
        if left_ok && right_ok && s > 0.0 {
            peaks.push(i);
        }
    }
    // A circle of equal scores (a rotationally symmetric scene) has no strict peak: take its first yaw.
    if peaks.is_empty() && scores.first().is_some_and(|c| c.score > 0.0) && circular {
        peaks.push(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(score: f32) -> Candidate {
        Candidate { pose: Pose2::default(), score }
    }

    #[test]
    fn peaks_wrap_around_when_circular() {
        let s: Vec<Candidate> = [5.0, 1.0, 2.0, 1.0, 4.0].map(cand).to_vec();
        let mut peaks = Vec::new();
        yaw_peaks(&s, true, &mut peaks);
        assert_eq!(peaks, vec![0, 2]);
        yaw_peaks(&s, false, &mut peaks);
        assert_eq!(peaks, vec![0, 2, 4]);
    }

    #[test]
    fn plateau_gives_one_peak() {
        let s: Vec<Candidate> = [1.0, 3.0, 3.0, 1.0].map(cand).to_vec();
        let mut peaks = Vec::new();
        yaw_peaks(&s, true, &mut peaks);
        assert_eq!(peaks, vec![1]);
        yaw_peaks(&[2.0; 5].map(cand), true, &mut peaks);
        assert_eq!(peaks, vec![0]);
        yaw_peaks(&[0.0; 5].map(cand), true, &mut peaks);
        assert!(peaks.is_empty());
    }
}
