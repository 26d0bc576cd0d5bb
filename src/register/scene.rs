//! Synthetic scenes seen from known poses (tests of registration and tracking).

use std::f64::consts::PI;

use super::{Geometry, Pose2};
use crate::bev::BevImage;
use crate::rng::Rng;

/// World points (x, y, weight) of a synthetic town: building outlines, poles and scattered clutter.
pub(crate) fn town(seed: u64) -> Vec<[f64; 3]> {
    let mut rng = Rng::new(seed);
    let mut pts = Vec::new();
    let wall = |pts: &mut Vec<[f64; 3]>, a: [f64; 2], b: [f64; 2], w: f64| {
        let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / 0.1).ceil() as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            pts.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), w]);
        }
    };
    for _ in 0..25 {
        let (cx, cy) = (rng.range(-45.0, 45.0), rng.range(-45.0, 45.0));
        let (hx, hy) = (rng.range(2.0, 8.0), rng.range(2.0, 8.0));
        let yaw = rng.range(0.0, PI);
        let (s, c) = yaw.sin_cos();
        let corner = |u: f64, v: f64| [cx + c * u - s * v, cy + s * u + c * v];
        let k = [corner(-hx, -hy), corner(hx, -hy), corner(hx, hy), corner(-hx, hy)];
        let w = rng.range(0.3, 1.0);
        for i in 0..4 {
            wall(&mut pts, k[i], k[(i + 1) % 4], w);
        }
    }
    for _ in 0..300 {
        pts.push([rng.range(-50.0, 50.0), rng.range(-50.0, 50.0), rng.range(1.0, 4.0)]);
    }
    pts
}

/// What a sensor at `pose` (world) sees of `world`: weights per cell capped at 10 and scaled to 255. Splatted
/// in the linear layout, then a split row and column (truncated cell indices) gets both its halves.
pub(crate) fn render(world: &[[f64; 3]], pose: Pose2, g: &Geometry) -> BevImage {
    let inv = pose.inverse();
    let l = g.linear();
    let mut linear = vec![0.0f64; l.rows * l.cols];
    for p in world {
        let s = inv.compose(&Pose2::new(p[0], p[1], 0.0));
        if !g.contains(s.x, s.y) {
            continue;
        }
        // Bilinear splat, so that sub-cell motion shows in the image.
        let [r, c] = l.pixel(s.x, s.y);
        let (fr, fc) = (r.floor(), c.floor());
        let (a, b) = (r - fr, c - fc);
        for (dr, dc, w) in [(0, 0, (1.0 - a) * (1.0 - b)), (0, 1, (1.0 - a) * b), (1, 0, a * (1.0 - b)), (1, 1, a * b)]
        {
            let (rr, cc) = (fr as i64 + dr, fc as i64 + dc);
            if rr >= 0 && cc >= 0 && (rr as usize) < l.rows && (cc as usize) < l.cols {
                linear[rr as usize * l.cols + cc as usize] += p[2] * w;
            }
        }
    }
    let mut acc = vec![0.0f64; g.rows * g.cols];
    for (i, v) in linear.iter().enumerate() {
        acc[g.source_index(0, i / l.cols) * g.cols + g.source_index(1, i % l.cols)] += v;
    }
    let max = acc.iter().map(|v| v.min(10.0)).fold(0.0, f64::max).max(1e-9);
    let px = acc.iter().map(|v| (v.min(10.0) / max * 255.0).round() as u8).collect();
    BevImage::from_pixels(g.rows, g.cols, px).unwrap()
}
