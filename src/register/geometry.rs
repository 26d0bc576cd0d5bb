//! Where the cells of a BEV image lie in its sensor frame.

use crate::bev::{BevParams, CellIndex};

/// The metric layout of a BEV image. Continuous pixel coordinates put the centre of cell (row r, column c) at
/// (r, c); a sensor-frame point (x forward, y left, metres) lies at row `sensor[0] - x / cell_size`, column
/// `sensor[1] - y / cell_size` (rows grow with -x, columns with -y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Image rows.
    pub(crate) rows: usize,
    /// Image columns.
    pub(crate) cols: usize,
    /// Cell edge, metres.
    pub(crate) cell_size: f64,
    /// The sensor's (row, column) in continuous pixel coordinates.
    pub sensor: [f64; 2],
    /// Data can only exist where `|x| < extent[0]` and `|y| < extent[1]` (the projection's crop), metres.
    pub(crate) extent: [f64; 2],
    /// With truncated cell indices, the (row, column) whose cells are twice as wide (they hold
    /// `-cell < x < cell`, the sensor at their centre). The engine splits them in two, which gives a linear
    /// layout one cell larger each way ([`Geometry::linear`]).
    pub(crate) split: Option<[usize; 2]>,
}

impl Geometry {
    /// The layout [`crate::bev::BevProjector`] produces with `params`. With [`CellIndex::Floor`] the sensor is
    /// the corner shared by cells `half_cells` and `half_cells + 1` (row = half - floor(x / cell), so cell
    /// `half_cells` spans x in [0, cell)); with [`CellIndex::Truncate`] it is the centre of cell
    /// (`half_cells`, `half_cells`), which then spans (-cell, cell): the linear layout is off by up to half a
    /// cell near the sensor axes there, the best a linear model does.
    pub(crate) fn from_bev_params(params: &BevParams) -> Self {
        let half = params.half_cells as f64;
        let cs = params.cell_size;
        let (centre, split) = match params.cell_index {
            CellIndex::Floor => (half + 0.5, None),
            CellIndex::Truncate => (half, Some([params.half_cells; 2])),
        };
        let side = params.side();
        let image_half = (half + 0.5) * cs;
        Geometry {
            rows: side,
            cols: side,
            cell_size: cs,
            sensor: [centre - params.cell_offset[0] / cs, centre - params.cell_offset[1] / cs],
            extent: [params.crop[0].min(image_half), params.crop[1].min(image_half)],
            split,
        }
    }

    /// The linear layout the engine registers in: with [`Geometry::split`], each double-width row and column
    /// split in two, so that every cell is `cell_size` wide and the sensor lies on the corner between the
    /// halves; otherwise the same layout.
    pub(crate) fn linear(&self) -> Geometry {
        match self.split {
            None => *self,
            Some(_) => Geometry {
                rows: self.rows + 1,
                cols: self.cols + 1,
                sensor: [self.sensor[0] + 0.5, self.sensor[1] + 0.5],
                split: None,
                ..*self
            },
        }
    }

    /// Row (axis 0) or column (axis 1) `i` of the linear layout: the one of this layout it comes from.
    pub(crate) fn source_index(&self, axis: usize, i: usize) -> usize {
        match self.split {
            Some(s) if i > s[axis] => i - 1,
            _ => i,
        }
    }

    /// The published KITTI BEV images (`BevParams::kitti_published_images`: 151 x 151, 0.4 m, truncated cell
    /// index, sensor at the centre of cell (75, 75), data within 25 m).
    pub fn kitti_published() -> Self {
        Geometry::from_bev_params(&BevParams::kitti_published_images())
    }

    /// Sensor-frame (x, y) of a continuous pixel position.
    pub(crate) fn metric(&self, row: f64, col: f64) -> [f64; 2] {
        [(self.sensor[0] - row) * self.cell_size, (self.sensor[1] - col) * self.cell_size]
    }

    /// Continuous pixel position (row, column) of a sensor-frame point.
    pub(crate) fn pixel(&self, x: f64, y: f64) -> [f64; 2] {
        [self.sensor[0] - x / self.cell_size, self.sensor[1] - y / self.cell_size]
    }

    /// True when a sensor-frame point lies where data can exist.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x.abs() < self.extent[0] && y.abs() < self.extent[1]
    }

    /// Check that the numbers can be used.
    pub(super) fn is_usable(&self) -> bool {
        let finite = self.cell_size.is_finite() && self.sensor.iter().chain(&self.extent).all(|v| v.is_finite());
        finite
            && self.cell_size > 0.0
            && self.extent.iter().all(|&e| e > 0.0)
            && (8..=4096).contains(&self.rows)
            && (8..=4096).contains(&self.cols)
            && self.split.is_none_or(|s| s[0] < self.rows && s[1] < self.cols)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn published_kitti_layout() {
        let g = Geometry::kitti_published();
        assert_eq!((g.rows, g.cols), (151, 151));
        assert_eq!(g.sensor, [75.0, 75.0]);
        // 10 m forward, 2 m left: row 75 - 25, column 75 - 5.
        let [r, c] = g.pixel(10.0, 2.0);
        assert!((r - 50.0).abs() < 1e-9 && (c - 70.0).abs() < 1e-9);
        let [x, y] = g.metric(r, c);
        assert!((x - 10.0).abs() < 1e-9 && (y - 2.0).abs() < 1e-9);
        assert!(g.contains(24.9, -24.9) && !g.contains(25.1, 0.0));
        assert_eq!(g.split, Some([75, 75]));
    }

    #[test]
    fn split_layout_is_linear() {
        let g = Geometry::kitti_published();
        let l = g.linear();
        assert_eq!((l.rows, l.cols, l.sensor, l.split), (152, 152, [75.5, 75.5], None));
        // Truncation: x = 1.0 m is row 75 - int(2.5) = 73, x = -1.0 m row 77, x = +-0.3 m row 75.
        let row_of = |x: f64| g.source_index(0, l.pixel(x, 0.0)[0].round() as usize);
        assert_eq!([row_of(1.0), row_of(-1.0), row_of(0.3), row_of(-0.3)], [73, 77, 75, 75]);
        // Each linear cell centre lies in the source cell it was copied from (cell r < 75 holds
        // [(75 - r) 0.4, (76 - r) 0.4), r > 75 holds ((74 - r) 0.4, (75 - r) 0.4]).
        for i in 0..l.rows {
            let x = l.metric(i as f64, 0.0)[0];
            let r = g.source_index(0, i) as f64;
            let (lo, hi) = if r < 75.0 {
                ((75.0 - r) * 0.4, (76.0 - r) * 0.4)
            } else if r > 75.0 {
                ((74.0 - r) * 0.4, (75.0 - r) * 0.4)
            } else {
                (-0.4, 0.4)
            };
            assert!(lo < x && x < hi, "linear row {i} at x = {x} outside source row {r}");
        }
        let floor = Geometry::from_bev_params(&BevParams::default());
        assert_eq!(floor.linear(), floor);
    }

    #[test]
    fn floor_layout_puts_the_sensor_on_a_corner() {
        let g = Geometry::from_bev_params(&BevParams::default());
        assert_eq!((g.sensor, g.split), ([75.5, 75.5], None));
        // x = 0.2 m is the centre of row 75 (75 - floor(0.5)).
        assert!((g.pixel(0.2, 0.2)[0] - 75.0).abs() < 1e-9);
    }
}
