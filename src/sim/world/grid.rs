//! A uniform 2-D grid of primitive indices over the town's footprint, and the walk of a ray's
//! footprint through it cell by cell (Amanatides and Woo).

use super::shapes::Vec3;
use super::town::Primitive;
use super::D_EPS;

/// Uniform 2-D grid of primitive indices (compressed rows: `starts[cell]..starts[cell + 1]`).
#[derive(Debug, Clone)]
pub(super) struct Grid {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    /// A grid of `cell`-sized squares over the footprints of `prims`.
    pub(super) fn build(prims: &[Primitive], cell: f64) -> Grid {
        let mut bounds = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for p in prims {
            let f = p.shape.footprint();
            bounds = [bounds[0].min(f[0]), bounds[1].min(f[1]), bounds[2].max(f[2]), bounds[3].max(f[3])];
        }
        if prims.is_empty() {
            bounds = [0.0, 0.0, 1.0, 1.0];
        }
        let nx = (((bounds[2] - bounds[0]) / cell).ceil() as usize).max(1);
        let ny = (((bounds[3] - bounds[1]) / cell).ceil() as usize).max(1);
        let origin = [bounds[0], bounds[1]];
        let range = |p: &Primitive| {
            let f = p.shape.footprint();
            let cx = |v: f64| (((v - origin[0]) / cell).floor().max(0.0) as usize).min(nx - 1);
            let cy = |v: f64| (((v - origin[1]) / cell).floor().max(0.0) as usize).min(ny - 1);
            (cx(f[0]), cy(f[1]), cx(f[2]), cy(f[3]))
        };
        let mut counts = vec![0u32; nx * ny + 1];
        for p in prims {
            let (x0, y0, x1, y1) = range(p);
            for iy in y0..=y1 {
                for ix in x0..=x1 {
                    counts[iy * nx + ix + 1] += 1;
                }
            }
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let starts = counts;
        let mut fill = starts.clone();
        let mut items = vec![0u32; starts[nx * ny] as usize];
        for (k, p) in prims.iter().enumerate() {
            let (x0, y0, x1, y1) = range(p);
            for iy in y0..=y1 {
                for ix in x0..=x1 {
                    let c = iy * nx + ix;
                    items[fill[c] as usize] = k as u32;
                    fill[c] += 1;
                }
            }
        }
        Grid { origin, cell, nx, ny, starts, items }
    }

    /// Walks the cells under the ray `o + t d`, `t` in `[t_min, t_max]`, in the order the ray crosses
    /// them: `visit` gets each cell's primitive indices and the `t` at which the ray leaves the cell,
    /// and ends the walk by returning true.
    pub(super) fn walk(&self, o: &Vec3, d: &Vec3, t_min: f64, t_max: f64, mut visit: impl FnMut(&[u32], f64) -> bool) {
        let lo = [self.origin[0], self.origin[1]];
        let hi = [lo[0] + self.nx as f64 * self.cell, lo[1] + self.ny as f64 * self.cell];
        let (oo, dd) = ([o.x, o.y], [d.x, d.y]);
        let (mut t0, mut t1) = (t_min, t_max);
        for i in 0..2 {
            if dd[i].abs() < D_EPS {
                if oo[i] < lo[i] || oo[i] > hi[i] {
                    return;
                }
            } else {
                let (ta, tb) = ((lo[i] - oo[i]) / dd[i], (hi[i] - oo[i]) / dd[i]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        if t0 > t1 {
            return;
        }
        let n = [self.nx, self.ny];
        let mut cell = [0usize; 2];
        let mut step = [0isize; 2];
        let mut t_next = [f64::INFINITY; 2];
        let mut t_delta = [f64::INFINITY; 2];
        for i in 0..2 {
            let p = oo[i] + dd[i] * t0;
            cell[i] = (((p - lo[i]) / self.cell).floor().max(0.0) as usize).min(n[i] - 1);
            if dd[i] > D_EPS {
                step[i] = 1;
                t_next[i] = (lo[i] + (cell[i] + 1) as f64 * self.cell - oo[i]) / dd[i];
                t_delta[i] = self.cell / dd[i];
            } else if dd[i] < -D_EPS {
                step[i] = -1;
                t_next[i] = (lo[i] + cell[i] as f64 * self.cell - oo[i]) / dd[i];
                t_delta[i] = -self.cell / dd[i];
            }
        }
        loop {
            let axis = if t_next[0] < t_next[1] { 0 } else { 1 };
            let t_exit = t_next[axis];
            if visit(self.cell_items(cell[0], cell[1]), t_exit) || t_exit > t1 {
                return;
            }
            let next = cell[axis] as isize + step[axis];
            if next < 0 || next >= n[axis] as isize {
                return;
            }
            cell[axis] = next as usize;
            t_next[axis] += t_delta[axis];
        }
    }

    fn cell_items(&self, ix: usize, iy: usize) -> &[u32] {
        let c = iy * self.nx + ix;
        &self.items[self.starts[c] as usize..self.starts[c + 1] as usize]
    }
}
