//! Point cloud -> BEV density image, the way BEVPlace's authors project a scan, with every number a parameter.
//!
//! Steps: drop non-finite points; crop to `|x| < crop[0]`, `|y| < crop[1]`, `|z| < crop[2]`; optional ground
//! removal; voxel downsample; count the downsampled points per `cell_size` cell, capped at `cap`; multiply by
//! `count_scale` (values above 255 saturate); scale so the maximum becomes 255; round half to even (as OpenCV's
//! `imwrite` of a float image does). Row = `half_cells - idx(x / cell_size)`, column = `half_cells - idx(y /
//! cell_size)`, where `idx` is floor or truncation (see [`CellIndex`]).

use serde::{Deserialize, Serialize};

use super::voxel::{VoxelDownsampler, VoxelOrigin};
use super::BevImage;
use crate::scan::ground::GroundEstimator;
use crate::scan::Point;

/// How ground returns are removed before downsampling.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Ground {
    /// Keep every point.
    #[default]
    None,
    /// Keep only points with `z > z_min` (sensor frame, metres).
    HeightCut {
        /// Points at or below this height are dropped.
        z_min: f64,
    },
    /// Keep only points more than `min_height_m` above the ground, whatever the mounting: the
    /// ground estimated from each scan (`estimate`: a robust plane through the lowest return of
    /// each 2 m cell, so the sensor's height and tilt), or a level plane `sensor_height_m` below
    /// the sensor (also for a scan that shows no ground).
    AbovePlane {
        /// Points at or below this height above the ground are dropped (m).
        min_height_m: f64,
        /// The sensor's height above the ground when it is not estimated (m).
        sensor_height_m: f64,
        /// Estimate the ground plane from each scan.
        estimate: bool,
    },
}

impl Ground {
    /// Whether two ground rules drop the same points: a height cut is the level plane's
    /// `AbovePlane` at `z_min = min_height_m - sensor_height_m` (to a micrometre: the maps of
    /// either spelling stay usable).
    pub(crate) fn same_cut(&self, other: &Ground) -> bool {
        let level = |g: &Ground| match *g {
            Ground::HeightCut { z_min } => Some(z_min),
            Ground::AbovePlane { min_height_m, sensor_height_m, estimate: false } => {
                Some(min_height_m - sensor_height_m)
            }
            _ => None,
        };
        match (level(self), level(other)) {
            (Some(a), Some(b)) => (a - b).abs() < 1e-6,
            _ => self == other,
        }
    }
}

/// How a coordinate becomes a cell index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CellIndex {
    /// `floor(v / cell_size)`.
    #[default]
    Floor,
    /// `trunc(v / cell_size)` (Python's `int()`): the cells either side of 0 are both index 0.
    Truncate,
}

/// Every number of the projection. The defaults are the facts published with the KITTI images; see
/// [`BevParams::kitti_published_images`] for the variant that reproduces those images pixel for pixel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BevParams {
    /// Keep points with `|x| < crop[0]`, `|y| < crop[1]`, `|z| < crop[2]`, metres.
    pub crop: [f64; 3],
    /// Ground removal, applied after the crop.
    pub ground: Ground,
    /// Voxel edge for downsampling, metres; `None` projects every point.
    pub voxel_size: Option<f64>,
    /// Where the voxel grid starts.
    pub voxel_origin: VoxelOrigin,
    /// Edge of an image cell, metres.
    pub cell_size: f64,
    /// The image is `2 * half_cells + 1` cells square; the sensor sits in cell (`half_cells`, `half_cells`).
    pub half_cells: usize,
    /// How a coordinate becomes a cell index.
    pub cell_index: CellIndex,
    /// Metres added to x and y before the cell index is taken.
    pub cell_offset: [f64; 2],
    /// Points counted per cell at most.
    pub cap: u8,
    /// Multiplier of the capped count before scaling to 255.
    pub count_scale: f64,
}

impl Default for BevParams {
    fn default() -> Self {
        BevParams {
            crop: [25.0; 3],
            ground: Ground::None,
            voxel_size: Some(0.4),
            voxel_origin: VoxelOrigin::MinBound,
            cell_size: 0.4,
            half_cells: 75,
            cell_index: CellIndex::Floor,
            cell_offset: [0.0; 2],
            cap: 10,
            count_scale: 10.0,
        }
    }
}

impl BevParams {
    /// The variant that reproduces the published KITTI images exactly (100% identical pixels on KITTI 00 frames
    /// 0 and 5; see docs/bev.md): points more than 0.53 m above a level ground 1.73 m below the sensor (KITTI's
    /// mounting: `z > -1.2`), a world-aligned 0.3 m voxel grid, truncated cell index.
    pub fn kitti_published_images() -> Self {
        BevParams {
            ground: Ground::AbovePlane { min_height_m: 0.53, sensor_height_m: 1.73, estimate: false },
            voxel_size: Some(0.3),
            voxel_origin: VoxelOrigin::World,
            cell_index: CellIndex::Truncate,
            ..BevParams::default()
        }
    }

    /// The published images' recipe for any mounting: the same, with the ground estimated from each
    /// scan (the default for new maps: the model was trained on such images).
    pub fn above_ground() -> Self {
        BevParams {
            ground: Ground::AbovePlane { min_height_m: 0.53, sensor_height_m: 1.73, estimate: true },
            ..BevParams::kitti_published_images()
        }
    }

    /// Whether `other` projects every scan as these do (equal, a height cut spelt either way).
    pub(crate) fn same_projection(&self, other: &BevParams) -> bool {
        self.ground.same_cut(&other.ground)
            && BevParams { ground: Ground::None, ..self.clone() } == BevParams { ground: Ground::None, ..other.clone() }
    }

    /// Image side in cells.
    pub(crate) fn side(&self) -> usize {
        2 * self.half_cells + 1
    }

    /// Longest length of any parameter (m), and of `sensor.max_range_m`: no LiDAR sees further.
    pub const MAX_LENGTH_M: f64 = 1000.0;
    /// Largest `count_scale`: at 255 a single point already saturates its cell, so larger scales
    /// give the same image.
    pub const MAX_COUNT_SCALE: f64 = 255.0;

    /// Check that every number is usable: lengths within [`BevParams::MAX_LENGTH_M`] (sizes above
    /// zero), `count_scale` in (0, [`BevParams::MAX_COUNT_SCALE`]].
    pub fn validate(&self) -> Result<(), BevParamError> {
        let max = BevParams::MAX_LENGTH_M;
        let check = |name: &'static str, v: f64, ok: bool, range: String| {
            if ok {
                Ok(())
            } else {
                Err(BevParamError { name, reason: format!("{v} must be within {range}") })
            }
        };
        let size = |name, v: f64| check(name, v, v > 0.0 && v <= max, format!("(0, {max}]"));
        let offset = |name, v: f64| check(name, v, v.abs() <= max, format!("[-{max}, {max}]"));
        for c in self.crop {
            size("crop", c)?;
        }
        if let Some(v) = self.voxel_size {
            size("voxel_size", v)?;
        }
        size("cell_size", self.cell_size)?;
        let scale = self.count_scale;
        let most = BevParams::MAX_COUNT_SCALE;
        check("count_scale", scale, scale > 0.0 && scale <= most, format!("(0, {most}]"))?;
        match self.ground {
            Ground::None => {}
            Ground::HeightCut { z_min } => offset("ground.z_min", z_min)?,
            Ground::AbovePlane { min_height_m, sensor_height_m, .. } => {
                offset("ground.min_height_m", min_height_m)?;
                check(
                    "ground.sensor_height_m",
                    sensor_height_m,
                    sensor_height_m.abs() <= max,
                    format!("[-{max}, {max}]"),
                )?;
            }
        }
        for v in self.cell_offset {
            offset("cell_offset", v)?;
        }
        if self.half_cells > 4096 {
            return Err(BevParamError { name: "half_cells", reason: format!("{} is above 4096", self.half_cells) });
        }
        if self.cap == 0 {
            return Err(BevParamError { name: "cap", reason: "must be at least 1".into() });
        }
        Ok(())
    }
}

/// A projection parameter that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("BEV parameter {name}: {reason}")]
pub struct BevParamError {
    /// The parameter.
    pub(crate) name: &'static str,
    /// What is wrong.
    pub(crate) reason: String,
}

/// What one projection kept and dropped.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProjectionStats {
    /// Points given.
    pub input: usize,
    /// Dropped for a NaN or infinite coordinate.
    pub(crate) non_finite: usize,
    /// Dropped by the crop.
    pub cropped: usize,
    /// Dropped as ground.
    pub ground: usize,
    /// The ground plane the scan was cut above: the sensor's height over it (m) and its tilt
    /// (degrees); `None` without an estimated ground (no `AbovePlane` estimate, or none found).
    pub(crate) ground_plane: Option<(f64, f64)>,
    /// Points after downsampling (occupied voxels).
    pub voxels: usize,
    /// Downsampled points that fell outside the image.
    pub(crate) outside: usize,
    /// The largest capped count of a cell (0 for an empty image).
    pub(crate) max_count: u8,
}

/// Projects clouds into BEV images, reusing its buffers: sized at construction, they grow only when a larger
/// cloud comes, so a steady stream of scans allocates nothing.
#[derive(Debug, Clone)]
pub struct BevProjector {
    params: BevParams,
    ground: GroundEstimator,
    kept: Vec<[f64; 3]>,
    voxels: VoxelDownsampler,
    counts: Vec<u8>,
    image: BevImage,
}

impl BevProjector {
    /// A projector for clouds of up to `max_points` points (larger ones make the buffers grow once).
    pub fn new(params: BevParams, max_points: usize) -> Result<Self, BevParamError> {
        params.validate()?;
        let side = params.side();
        Ok(BevProjector {
            kept: Vec::with_capacity(max_points),
            voxels: VoxelDownsampler::with_capacity(max_points),
            counts: vec![0; side * side],
            image: BevImage::zeros(side, side),
            ground: GroundEstimator::default(),
            params,
        })
    }

    /// The parameters.
    pub(crate) fn params(&self) -> &BevParams {
        &self.params
    }

    /// The image of the last projection (all zero before the first).
    pub fn image(&self) -> &BevImage {
        &self.image
    }

    /// Project `points`; the result is in [`BevProjector::image`].
    pub fn project(&mut self, points: &[Point]) -> ProjectionStats {
        let p = &self.params;
        let mut stats = ProjectionStats { input: points.len(), ..ProjectionStats::default() };
        let plane = match p.ground {
            Ground::AbovePlane { estimate: true, .. } => self.ground.estimate(points.iter().map(|q| [q.x, q.y, q.z])),
            _ => None,
        };
        stats.ground_plane = plane.map(|g| (g.height_m, g.tilt_rad().to_degrees()));
        let is_ground = |v: &[f64; 3]| match (p.ground, plane) {
            (Ground::None, _) => false,
            (Ground::HeightCut { z_min }, _) => v[2] <= z_min,
            (Ground::AbovePlane { min_height_m, .. }, Some(g)) => g.height_of(&(*v).into()) <= min_height_m,
            (Ground::AbovePlane { min_height_m, sensor_height_m, .. }, None) => v[2] <= min_height_m - sensor_height_m,
        };
        self.kept.clear();
        for pt in points {
            if !pt.is_finite() {
                stats.non_finite += 1;
                continue;
            }
            let v = [pt.x as f64, pt.y as f64, pt.z as f64];
            if !(v[0].abs() < p.crop[0] && v[1].abs() < p.crop[1] && v[2].abs() < p.crop[2]) {
                stats.cropped += 1;
                continue;
            }
            if is_ground(&v) {
                stats.ground += 1;
                continue;
            }
            self.kept.push(v);
        }
        let centroids = match p.voxel_size {
            Some(size) => self.voxels.downsample(&self.kept, size, p.voxel_origin),
            None => &self.kept,
        };
        stats.voxels = centroids.len();
        let side = p.side();
        self.counts.fill(0);
        for c in centroids {
            let (Some(row), Some(col)) = (cell(p, c[0], p.cell_offset[0]), cell(p, c[1], p.cell_offset[1])) else {
                stats.outside += 1;
                continue;
            };
            let n = &mut self.counts[row * side + col];
            if *n < p.cap {
                *n += 1;
            }
        }
        stats.max_count = self.counts.iter().copied().max().unwrap_or(0);
        let out = self.image.pixels_mut();
        if stats.max_count == 0 {
            out.fill(0);
            return stats;
        }
        // As numpy does it: (count * scale, saturated at 255) / max * 255, then rounded half to even.
        let max = (stats.max_count as f64 * p.count_scale).min(255.0);
        for (o, &n) in out.iter_mut().zip(&self.counts) {
            let v = (n as f64 * p.count_scale).min(255.0);
            *o = (v / max * 255.0).round_ties_even().clamp(0.0, 255.0) as u8;
        }
        stats
    }
}

/// The image row (for x) or column (for y) of coordinate `v`, if inside the image.
fn cell(p: &BevParams, v: f64, offset: f64) -> Option<usize> {
    let q = (v + offset) / p.cell_size;
    let idx = match p.cell_index {
        CellIndex::Floor => q.floor(),
        CellIndex::Truncate => q.trunc(),
    };
    let i = p.half_cells as f64 - idx;
    (i >= 0.0 && i < p.side() as f64).then_some(i as usize)
}

/// Project `points` with `params` (a one-off convenience; reuse a [`BevProjector`] for a stream of scans).
#[cfg(test)]
pub fn project(params: &BevParams, points: &[Point]) -> Result<(BevImage, ProjectionStats), BevParamError> {
    let mut projector = BevProjector::new(params.clone(), points.len())?;
    let stats = projector.project(points);
    Ok((projector.image, stats))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f32, y: f32, z: f32) -> Point {
        Point::new(x, y, z, 0.0)
    }

    fn px(img: &BevImage, row: usize, col: usize) -> u8 {
        img.pixels()[row * img.width() + col]
    }

    #[test]
    fn empty_cloud_is_all_zero() {
        let (img, stats) = project(&BevParams::default(), &[]).unwrap();
        assert_eq!((img.height(), img.width()), (151, 151));
        assert!(img.pixels().iter().all(|&v| v == 0));
        assert_eq!(stats, ProjectionStats::default());
    }

    #[test]
    fn single_point_is_255_at_its_cell() {
        let (img, stats) = project(&BevParams::default(), &[pt(1.0, -2.1, 0.5)]).unwrap();
        // row = 75 - floor(1.0 / 0.4) = 73; col = 75 - floor(-2.1 / 0.4) = 75 + 6 = 81.
        assert_eq!(px(&img, 73, 81), 255);
        assert_eq!(img.pixels().iter().filter(|&&v| v != 0).count(), 1);
        assert_eq!(stats.max_count, 1);
    }

    #[test]
    fn non_finite_points_are_dropped_and_counted() {
        let pts =
            [pt(f32::NAN, 0.0, 0.0), pt(0.0, f32::INFINITY, 0.0), pt(0.0, 0.0, f32::NEG_INFINITY), pt(0.1, 0.1, 0.0)];
        let (img, stats) = project(&BevParams::default(), &pts).unwrap();
        assert_eq!(stats.non_finite, 3);
        assert_eq!(stats.voxels, 1);
        assert_eq!(px(&img, 75, 75), 255);
    }

    #[test]
    fn crop_is_strict_and_cells_on_boundaries_floor() {
        let pts = [pt(25.0, 0.0, 0.0), pt(0.0, -25.0, 0.0), pt(0.0, 0.0, 25.0), pt(24.999, 0.0, 0.0)];
        let (img, stats) = project(&BevParams::default(), &pts).unwrap();
        assert_eq!(stats.cropped, 3);
        // 24.999 / 0.4 = 62.4975 -> row 13.
        assert_eq!(px(&img, 13, 75), 255);
        // A point exactly on a cell boundary belongs to the cell above it. With 0.5 m cells the boundaries are
        // exact in binary: x = 0.5 -> floor 1 -> row 74; x = -0.5 -> floor -1 -> row 76. (No voxels: points as is.)
        let params = BevParams { voxel_size: None, cell_size: 0.5, ..BevParams::default() };
        for (x, row) in [(0.5f32, 74), (-0.5, 76), (0.0, 75), (-0.0001, 76), (24.999, 26)] {
            let (img, _) = project(&params, &[pt(x, 0.0, 0.0)]).unwrap();
            assert_eq!(px(&img, row, 75), 255, "x = {x}");
        }
        // With 0.4 m cells the f32 value nearest -0.4 is -0.4000000059604645, just below the boundary: row 77,
        // as numpy computes it for the same float32 point.
        let params = BevParams { voxel_size: None, ..BevParams::default() };
        let (img, _) = project(&params, &[pt(-0.4, 0.0, 0.0)]).unwrap();
        assert_eq!(px(&img, 77, 75), 255);
        let trunc = BevParams { cell_index: CellIndex::Truncate, ..params };
        let (img, _) = project(&trunc, &[pt(-0.3, 0.0, 0.0)]).unwrap();
        assert_eq!(px(&img, 75, 75), 255, "truncation maps -0.3 to cell 0");
    }

    #[test]
    fn outside_grid_is_counted_not_wrapped() {
        let params = BevParams { crop: [100.0; 3], voxel_size: None, ..BevParams::default() };
        let (img, stats) = project(&params, &[pt(40.0, 0.0, 0.0), pt(-30.3, 0.0, 0.0), pt(0.0, 0.0, 0.0)]).unwrap();
        assert_eq!(stats.outside, 2);
        assert_eq!(px(&img, 75, 75), 255);
    }

    #[test]
    fn counts_cap_scale_and_round_half_to_even() {
        let params = BevParams { voxel_size: None, ..BevParams::default() };
        // Cell A gets 12 points (capped at 10), cell B 3, cell C 1: 30 / 100 * 255 = 76.5 -> 76; 10 -> 25.5 -> 26.
        let mut pts = vec![pt(0.1, 0.1, 0.0); 12];
        pts.extend([pt(2.1, 0.1, 0.0); 3]);
        pts.push(pt(4.1, 0.1, 0.0));
        let (img, stats) = project(&params, &pts).unwrap();
        assert_eq!(stats.max_count, 10);
        assert_eq!((px(&img, 75, 75), px(&img, 70, 75), px(&img, 65, 75)), (255, 76, 26));
    }

    #[test]
    fn ground_height_cut_is_strict() {
        let params = BevParams { ground: Ground::HeightCut { z_min: -1.0 }, ..BevParams::default() };
        let (_, stats) = project(&params, &[pt(0.0, 0.0, -1.0), pt(0.0, 0.0, -1.5), pt(0.0, 0.0, -0.99)]).unwrap();
        assert_eq!((stats.ground, stats.voxels), (2, 1));
    }

    /// A street seen from `height` m above its ground, pitched by `pitch_deg`: ground returns every
    /// 0.35 m, two walls and a few boxes 1-3 m tall on it.
    fn street(height: f64, pitch_deg: f64) -> Vec<Point> {
        let tilt = nalgebra::Rotation3::from_euler_angles(0.0, pitch_deg.to_radians(), 0.0);
        let mut world = Vec::new();
        for i in -60..60 {
            for j in -60..60 {
                world.push([i as f64 * 0.35 + 0.1, j as f64 * 0.35 + 0.05, 0.0]);
            }
            for h in 0..12 {
                let (a, z) = (i as f64 * 0.35, 0.8 + h as f64 * 0.25);
                world.push([a, 9.0, z]);
                world.push([a, -7.5, z]);
            }
        }
        for (x, y) in [(5.0, 2.0), (-8.0, -3.0), (12.0, -1.0)] {
            for k in 0..40 {
                world.push([x + (k % 5) as f64 * 0.2, y + (k / 5) as f64 * 0.2, 1.0 + (k % 3) as f64 * 0.5]);
            }
        }
        world
            .iter()
            .map(|w| {
                let p = tilt * nalgebra::Vector3::new(w[0], w[1], w[2] - height);
                pt(p.x as f32, p.y as f32, p.z as f32)
            })
            .collect()
    }

    /// Non-zero cells of `a` also non-zero in `b`, over those of either.
    fn iou(a: &BevImage, b: &BevImage) -> f64 {
        let both = a.pixels().iter().zip(b.pixels()).filter(|(x, y)| **x != 0 && **y != 0).count();
        let either = a.pixels().iter().zip(b.pixels()).filter(|(x, y)| **x != 0 || **y != 0).count();
        both as f64 / either.max(1) as f64
    }

    /// The ground comes off whatever the mounting: a rover at 0.5 m, KITTI's car at 1.73 m, a mast
    /// at 4 m tilted by 6 degrees all see the street's structure alone. KITTI's fixed cut (z > -1.2)
    /// keeps the rover's whole ground and drops the mast's structure below 2.8 m.
    #[test]
    fn above_ground_removes_the_ground_for_any_mounting() {
        let structure = |height: f64, pitch: f64, params: &BevParams| project(params, &street(height, pitch)).unwrap();
        let (car, car_stats) = structure(1.73, 0.0, &BevParams::above_ground());
        let (published, _) = structure(1.73, 0.0, &BevParams::kitti_published_images());
        assert!(iou(&car, &published) > 0.98, "at KITTI's mounting both cut alike: {}", iou(&car, &published));
        assert!((car_stats.ground_plane.unwrap().0 - 1.73).abs() < 0.02, "{car_stats:?}");
        for (height, pitch) in [(0.5, 0.0), (4.0, 6.0)] {
            let (img, stats) = structure(height, pitch, &BevParams::above_ground());
            let (h, tilt) = stats.ground_plane.expect("a ground");
            assert!((h - height).abs() < 0.05 && (tilt - pitch).abs() < 0.3, "{height} m, {pitch} deg: {stats:?}");
            assert!(iou(&img, &car) > 0.9, "{height} m: {:.3} of the car's cells", iou(&img, &car));
            let (fixed, _) = structure(height, pitch, &BevParams::kitti_published_images());
            assert!(iou(&fixed, &car) < 0.6, "{height} m with z > -1.2: {:.3}", iou(&fixed, &car));
        }
    }

    #[test]
    fn bad_params_are_refused() {
        for params in [
            BevParams { voxel_size: Some(0.0), ..BevParams::default() },
            BevParams { cell_size: f64::NAN, ..BevParams::default() },
            BevParams { cap: 0, ..BevParams::default() },
            BevParams { crop: [25.0, -1.0, 25.0], ..BevParams::default() },
            BevParams { half_cells: 10_000, ..BevParams::default() },
        ] {
            assert!(BevProjector::new(params, 0).is_err());
        }
        assert!(BevParams::kitti_published_images().validate().is_ok());
    }

    #[test]
    fn projector_reuses_buffers() {
        let pts: Vec<Point> =
            (0..1000).map(|i| pt((i % 50) as f32 * 0.37 - 9.0, (i / 50) as f32 * 0.41, 0.0)).collect();
        let mut projector = BevProjector::new(BevParams::default(), pts.len()).unwrap();
        let first = projector.project(&pts);
        let ptrs = (projector.kept.as_ptr(), projector.voxels.capacity(), projector.image.pixels().as_ptr());
        let image = projector.image().clone();
        let second = projector.project(&pts);
        assert_eq!(first, second);
        assert_eq!(&image, projector.image());
        assert_eq!((projector.kept.as_ptr(), projector.voxels.capacity(), projector.image.pixels().as_ptr()), ptrs);
    }
}
