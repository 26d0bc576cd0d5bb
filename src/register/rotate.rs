//! Rotating a BEV image about its sensor, to make rotated queries with a known answer.

use super::geometry::Geometry;
use crate::bev::BevImage;

/// Write into `dst` the content of `src` rotated counter-clockwise by `angle` (rad) about the sensor
/// (`geometry.sensor`; cell (75, 75) of the published KITTI images): a point at sensor-frame p in `src` lands at
/// R(angle) p in `dst`. `dst` is what the same sensor would see yawed by -angle, so registering `dst` (query)
/// against `src` (reference) gives the pose (0, 0, -angle). Bilinear interpolation, rounded; cells that map
/// outside `src` become 0. `dst` takes `src`'s size (it allocates only when its size differs).
pub fn rotate_image(src: &BevImage, geometry: &Geometry, angle: f64, dst: &mut BevImage) {
    let (rows, cols) = (src.height(), src.width());
    if dst.height() != rows || dst.width() != cols {
        *dst = BevImage::zeros(rows, cols);
    }
    let (s, c) = angle.sin_cos();
    let [sr, sc] = geometry.sensor;
    let px = src.pixels();
    let out = dst.pixels_mut();
    for r in 0..rows {
        for col in 0..cols {
            // Pixel offsets from the sensor rotate like (x, y) = -(offsets) * cell: by R(-angle) back to src.
            let (du, dv) = (r as f64 - sr, col as f64 - sc);
            let u = sr + c * du + s * dv;
            let v = sc - s * du + c * dv;
            out[r * cols + col] = sample(px, rows, cols, u, v);
        }
    }
}

fn sample(px: &[u8], rows: usize, cols: usize, u: f64, v: f64) -> u8 {
    let (fu, fv) = (u.floor(), v.floor());
    let (a, b) = (u - fu, v - fv);
    let at = |i: f64, j: f64| -> f64 {
        if i < 0.0 || j < 0.0 || i >= rows as f64 || j >= cols as f64 {
            0.0
        } else {
            px[i as usize * cols + j as usize] as f64
        }
    };
    let value = (1.0 - a) * ((1.0 - b) * at(fu, fv) + b * at(fu, fv + 1.0))
        + a * ((1.0 - b) * at(fu + 1.0, fv) + b * at(fu + 1.0, fv + 1.0));
    value.round().clamp(0.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quarter_turn_moves_forward_to_left() {
        let g = Geometry::kitti_published();
        let mut img = BevImage::zeros(151, 151);
        // 10 m forward: row 50, column 75. Rotated +90 degrees it is 10 m left: row 75, column 50.
        img.pixels_mut()[50 * 151 + 75] = 200;
        let mut out = BevImage::zeros(1, 1);
        rotate_image(&img, &g, std::f64::consts::FRAC_PI_2, &mut out);
        assert_eq!(out.pixels()[75 * 151 + 50], 200);
        assert_eq!(out.pixels().iter().filter(|&&p| p > 0).count(), 1);
    }

    #[test]
    fn zero_angle_is_identity_and_full_turn_nearly() {
        let g = Geometry::kitti_published();
        let pixels: Vec<u8> = (0..151 * 151).map(|i| ((i * 37) % 251) as u8).collect();
        let img = BevImage::from_pixels(151, 151, pixels).unwrap();
        let mut out = BevImage::zeros(151, 151);
        rotate_image(&img, &g, 0.0, &mut out);
        assert_eq!(out, img);
        rotate_image(&img, &g, 2.0 * std::f64::consts::PI, &mut out);
        let differ = out.pixels().iter().zip(img.pixels()).filter(|(a, b)| a.abs_diff(**b) > 1).count();
        assert!(differ < 10, "{differ}");
    }
}
