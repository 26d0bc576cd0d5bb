//! A procedural town and ray casting against it.
//!
//! The town is a grid of city blocks separated by streets (all sizes in [`TownConfig`]). Street
//! lines run along `x = i * pitch` and `y = j * pitch` (`pitch = block + street`). Across a
//! street, seen from a block edge: 3 m of sidewalk (poles, trees), a 2 m parking lane (parked
//! cars), the carriageway with a dashed centre line, then the same mirrored. Blocks hold
//! buildings along their edges (boxes, some slightly rotated about z), walls in the gaps and a
//! shed inside. The ground is one plane with a mild seed-dependent slope; its albedo depends on
//! where a ray lands (asphalt, marking, sidewalk, lot).
//!
//! Ray casting: the ground analytically, everything else through a uniform 2-D grid of
//! primitive indices walked cell by cell (Amanatides and Woo) along the ray's footprint.
//! Frame: x east, y north, z up, metres.

use nalgebra::Vector3;

use super::rng::Rng;

/// 3-vector of the simulation (f64: 2 mm at 200 m needs more than f32 gives comfortably).
pub type Vec3 = Vector3<f64>;

/// Ray parameters below this are ignored (self-intersection guard), metres.
const T_EPS: f64 = 1e-6;
/// Direction components below this count as zero.
const D_EPS: f64 = 1e-12;
/// Outward width of the sidewalk, from a block edge (m).
const SIDEWALK_M: f64 = 3.0;
/// Outward width of the parking lane, after the sidewalk (m).
const PARKING_M: f64 = 2.0;

/// What a surface is made of; sets its albedo range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Material {
    /// Carriageway.
    Asphalt,
    /// Painted centre line.
    Marking,
    /// Sidewalk concrete.
    Sidewalk,
    /// Ground inside blocks and outside the town.
    Lot,
    /// Building facade.
    Facade,
    /// Garden or boundary wall.
    Wall,
    /// Street light pole and arm (metal).
    Pole,
    /// Tree trunk.
    Trunk,
    /// Tree crown.
    Foliage,
    /// Car body.
    Car,
}

impl Material {
    /// Typical diffuse albedo (0..1; above 1 would be retroreflective).
    pub fn albedo(self) -> f64 {
        match self {
            Material::Asphalt => 0.08,
            Material::Marking => 0.55,
            Material::Sidewalk => 0.25,
            Material::Lot => 0.18,
            Material::Facade => 0.35,
            Material::Wall => 0.3,
            Material::Pole => 0.45,
            Material::Trunk => 0.22,
            Material::Foliage => 0.12,
            Material::Car => 0.4,
        }
    }
}

/// A box with vertical sides, rotated by `yaw` about the vertical through its centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZBox {
    /// Centre x, y.
    pub center: [f64; 2],
    /// Half extents along the box's own x and y axes.
    pub half: [f64; 2],
    /// Rotation about z (rad, counter-clockwise).
    pub yaw: f64,
    /// Bottom height.
    pub z0: f64,
    /// Top height.
    pub z1: f64,
    cos: f64,
    sin: f64,
}

impl ZBox {
    /// A box centred at `(cx, cy)` with half extents `(hx, hy)`, rotated by `yaw`, spanning `z0..z1`.
    pub fn new(cx: f64, cy: f64, hx: f64, hy: f64, yaw: f64, z0: f64, z1: f64) -> ZBox {
        ZBox { center: [cx, cy], half: [hx, hy], yaw, z0, z1, cos: yaw.cos(), sin: yaw.sin() }
    }

    /// Nearest entry point in `[t_min, t_max]` of a ray starting outside: distance and outward normal.
    pub fn intersect(&self, o: &Vec3, d: &Vec3, t_min: f64, t_max: f64) -> Option<(f64, Vec3)> {
        let (c, s) = (self.cos, self.sin);
        let (px, py) = (o.x - self.center[0], o.y - self.center[1]);
        let lo = [c * px + s * py, -s * px + c * py, o.z];
        let ld = [c * d.x + s * d.y, -s * d.x + c * d.y, d.z];
        let min = [-self.half[0], -self.half[1], self.z0];
        let max = [self.half[0], self.half[1], self.z1];
        let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut axis = 0;
        for i in 0..3 {
            if ld[i].abs() < D_EPS {
                if lo[i] < min[i] || lo[i] > max[i] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / ld[i];
            let (mut ta, mut tb) = ((min[i] - lo[i]) * inv, (max[i] - lo[i]) * inv);
            if ta > tb {
                core::mem::swap(&mut ta, &mut tb);
            }
            if ta > t_near {
                t_near = ta;
                axis = i;
            }
            t_far = t_far.min(tb);
            if t_near > t_far {
                return None;
            }
        }
        if t_near < t_min || t_near > t_max {
            return None;
        }
        let mut ln = [0.0; 3];
        ln[axis] = -ld[axis].signum();
        let normal = Vec3::new(c * ln[0] - s * ln[1], s * ln[0] + c * ln[1], ln[2]);
        Some((t_near, normal))
    }

    /// Footprint bounds `[xmin, ymin, xmax, ymax]`.
    pub fn footprint(&self) -> [f64; 4] {
        let ex = self.half[0] * self.cos.abs() + self.half[1] * self.sin.abs();
        let ey = self.half[0] * self.sin.abs() + self.half[1] * self.cos.abs();
        [self.center[0] - ex, self.center[1] - ey, self.center[0] + ex, self.center[1] + ey]
    }
}

/// A vertical cylinder with flat caps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    /// Axis x, y.
    pub center: [f64; 2],
    /// Radius.
    pub radius: f64,
    /// Bottom height.
    pub z0: f64,
    /// Top height.
    pub z1: f64,
}

impl Cylinder {
    /// Nearest entry point in `[t_min, t_max]` of a ray starting outside: distance and outward normal.
    pub fn intersect(&self, o: &Vec3, d: &Vec3, t_min: f64, t_max: f64) -> Option<(f64, Vec3)> {
        let (ox, oy) = (o.x - self.center[0], o.y - self.center[1]);
        let r2 = self.radius * self.radius;
        let mut best: Option<(f64, Vec3)> = None;
        let mut limit = t_max;
        let a = d.x * d.x + d.y * d.y;
        if a > D_EPS {
            let b = ox * d.x + oy * d.y;
            let c = ox * ox + oy * oy - r2;
            let disc = b * b - a * c;
            if disc >= 0.0 {
                let t = (-b - disc.sqrt()) / a;
                let z = o.z + t * d.z;
                if t >= t_min && t <= limit && z >= self.z0 && z <= self.z1 {
                    let n = Vec3::new((ox + t * d.x) / self.radius, (oy + t * d.y) / self.radius, 0.0);
                    best = Some((t, n));
                    limit = t;
                }
            }
        }
        // Caps, only from outside: the top seen from above, the bottom from below.
        for (zc, nz, facing) in [(self.z1, 1.0, d.z < -D_EPS), (self.z0, -1.0, d.z > D_EPS)] {
            if !facing {
                continue;
            }
            let t = (zc - o.z) / d.z;
            if t >= t_min && t <= limit {
                let (x, y) = (ox + t * d.x, oy + t * d.y);
                if x * x + y * y <= r2 {
                    best = Some((t, Vec3::new(0.0, 0.0, nz)));
                    limit = t;
                }
            }
        }
        best
    }

    /// Footprint bounds `[xmin, ymin, xmax, ymax]`.
    pub fn footprint(&self) -> [f64; 4] {
        let [x, y] = self.center;
        [x - self.radius, y - self.radius, x + self.radius, y + self.radius]
    }
}

/// An axis-aligned ellipsoid (a sphere when all radii are equal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid {
    /// Centre.
    pub center: Vec3,
    /// Semi-axes along x, y and z.
    pub radii: Vec3,
}

impl Ellipsoid {
    /// Nearest entry point in `[t_min, t_max]` of a ray starting outside: distance and outward normal.
    pub fn intersect(&self, o: &Vec3, d: &Vec3, t_min: f64, t_max: f64) -> Option<(f64, Vec3)> {
        let oc = (o - self.center).component_div(&self.radii);
        let dd = d.component_div(&self.radii);
        let a = dd.dot(&dd);
        let b = oc.dot(&dd);
        let c = oc.dot(&oc) - 1.0;
        let disc = b * b - a * c;
        if disc < 0.0 || a < D_EPS {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        if t < t_min || t > t_max {
            return None;
        }
        let p = o + d * t - self.center;
        let r2 = self.radii.component_mul(&self.radii);
        Some((t, p.component_div(&r2).normalize()))
    }

    /// Footprint bounds `[xmin, ymin, xmax, ymax]`.
    pub fn footprint(&self) -> [f64; 4] {
        let (c, r) = (self.center, self.radii);
        [c.x - r.x, c.y - r.y, c.x + r.x, c.y + r.y]
    }
}

/// The geometry of a primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Building, wall, car, arm, shed.
    Box(ZBox),
    /// Pole, trunk.
    Cylinder(Cylinder),
    /// Tree crown.
    Ellipsoid(Ellipsoid),
}

impl Shape {
    /// Nearest entry point in `[t_min, t_max]`: distance and outward unit normal.
    pub fn intersect(&self, o: &Vec3, d: &Vec3, t_min: f64, t_max: f64) -> Option<(f64, Vec3)> {
        match self {
            Shape::Box(b) => b.intersect(o, d, t_min, t_max),
            Shape::Cylinder(c) => c.intersect(o, d, t_min, t_max),
            Shape::Ellipsoid(e) => e.intersect(o, d, t_min, t_max),
        }
    }

    /// Footprint bounds `[xmin, ymin, xmax, ymax]`.
    pub fn footprint(&self) -> [f64; 4] {
        match self {
            Shape::Box(b) => b.footprint(),
            Shape::Cylinder(c) => c.footprint(),
            Shape::Ellipsoid(e) => e.footprint(),
        }
    }

    /// Highest point.
    pub fn top(&self) -> f64 {
        match self {
            Shape::Box(b) => b.z1,
            Shape::Cylinder(c) => c.z1,
            Shape::Ellipsoid(e) => e.center.z + e.radii.z,
        }
    }
}

/// One object of the town.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// Geometry.
    pub shape: Shape,
    /// Surface material.
    pub material: Material,
    /// Diffuse albedo of this object (0..1).
    pub albedo: f64,
}

/// The ground: the plane `z = z0 + gx * x + gy * y`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ground {
    /// Height at the origin.
    pub z0: f64,
    /// Slope along x (dz/dx).
    pub gx: f64,
    /// Slope along y (dz/dy).
    pub gy: f64,
}

impl Ground {
    /// Ground height at `(x, y)`.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        self.z0 + self.gx * x + self.gy * y
    }

    /// Where a ray meets the ground from above, in `[t_min, t_max]`: distance and upward normal.
    pub fn intersect(&self, o: &Vec3, d: &Vec3, t_min: f64, t_max: f64) -> Option<(f64, Vec3)> {
        let denom = d.z - self.gx * d.x - self.gy * d.y;
        if denom > -D_EPS {
            return None;
        }
        let t = (self.height(o.x, o.y) - o.z) / denom;
        if t < t_min || t > t_max {
            return None;
        }
        Some((t, Vec3::new(-self.gx, -self.gy, 1.0).normalize()))
    }
}

/// Sizes of the town.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TownConfig {
    /// City blocks along x.
    pub blocks_x: usize,
    /// City blocks along y.
    pub blocks_y: usize,
    /// Side of a square block (m).
    pub block_m: f64,
    /// Street width between blocks, sidewalks included (m).
    pub street_m: f64,
    /// Cell size of the acceleration grid (m).
    pub cell_m: f64,
    /// Largest ground slope (dz/dx and dz/dy each drawn in +-this).
    pub max_slope: f64,
}

impl Default for TownConfig {
    fn default() -> Self {
        TownConfig { blocks_x: 4, blocks_y: 3, block_m: 60.0, street_m: 20.0, cell_m: 5.0, max_slope: 0.004 }
    }
}

impl TownConfig {
    /// Distance between neighbouring street centre lines.
    pub fn pitch(&self) -> f64 {
        self.block_m + self.street_m
    }
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray.
    pub t: f64,
    /// Outward unit normal at the hit.
    pub normal: Vec3,
    /// Material hit.
    pub material: Material,
    /// Albedo at the hit (0..1).
    pub albedo: f64,
}

/// Uniform 2-D grid of primitive indices (compressed rows: `starts[cell]..starts[cell + 1]`).
#[derive(Debug, Clone)]
struct Grid {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    fn build(prims: &[Primitive], bounds: [f64; 4], cell: f64) -> Grid {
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

    fn cell_items(&self, ix: usize, iy: usize) -> &[u32] {
        let c = iy * self.nx + ix;
        &self.items[self.starts[c] as usize..self.starts[c + 1] as usize]
    }
}

/// The town: ground, primitives and the grid over them.
#[derive(Debug, Clone)]
pub struct World {
    config: TownConfig,
    ground: Ground,
    prims: Vec<Primitive>,
    grid: Grid,
    top: f64,
}

/// A block edge seen as a street side: `start + a * along + b * out` with `a` in `0..len`,
/// `b > 0` towards the street.
struct Side {
    start: [f64; 2],
    along: [f64; 2],
    out: [f64; 2],
    len: f64,
}

impl Side {
    fn at(&self, a: f64, b: f64) -> [f64; 2] {
        [self.start[0] + a * self.along[0] + b * self.out[0], self.start[1] + a * self.along[1] + b * self.out[1]]
    }

    fn yaw(&self) -> f64 {
        self.along[1].atan2(self.along[0])
    }
}

impl World {
    /// Generates the town of `seed`. Same seed and configuration: the same town, primitive for primitive.
    pub fn generate(seed: u64, config: TownConfig) -> World {
        let mut rng = Rng::stream(seed, 0x70_77_6E); // "town"
        let ground = Ground {
            z0: 0.0,
            gx: rng.range(-1.0, 1.0) * config.max_slope,
            gy: rng.range(-1.0, 1.0) * config.max_slope,
        };
        let mut prims = Vec::new();
        let pitch = config.pitch();
        let half_street = config.street_m / 2.0;
        for j in 0..config.blocks_y {
            for i in 0..config.blocks_x {
                let x0 = i as f64 * pitch + half_street;
                let y0 = j as f64 * pitch + half_street;
                let (x1, y1) = (x0 + config.block_m, y0 + config.block_m);
                let sides = [
                    Side { start: [x0, y0], along: [1.0, 0.0], out: [0.0, -1.0], len: config.block_m },
                    Side { start: [x1, y0], along: [0.0, 1.0], out: [1.0, 0.0], len: config.block_m },
                    Side { start: [x1, y1], along: [-1.0, 0.0], out: [0.0, 1.0], len: config.block_m },
                    Side { start: [x0, y1], along: [0.0, -1.0], out: [-1.0, 0.0], len: config.block_m },
                ];
                for side in &sides {
                    add_side(&mut prims, &mut rng, &ground, side, config.block_m / 2.0 - 2.0);
                }
                if rng.chance(0.6) {
                    let (cx, cy) = (x0 + config.block_m / 2.0, y0 + config.block_m / 2.0);
                    let g = ground.height(cx, cy);
                    let shed = ZBox::new(
                        cx,
                        cy,
                        rng.range(1.5, 4.0),
                        rng.range(1.5, 4.0),
                        rng.range(0.0, core::f64::consts::PI),
                        g - 0.5,
                        g + 3.0,
                    );
                    push(&mut prims, Shape::Box(shed), Material::Facade, rng.range(0.2, 0.5));
                }
            }
        }
        let mut bounds = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        let mut top = ground.z0;
        for p in &prims {
            let f = p.shape.footprint();
            bounds = [bounds[0].min(f[0]), bounds[1].min(f[1]), bounds[2].max(f[2]), bounds[3].max(f[3])];
            top = top.max(p.shape.top());
        }
        if prims.is_empty() {
            bounds = [0.0, 0.0, 1.0, 1.0];
        }
        let grid = Grid::build(&prims, bounds, config.cell_m);
        World { config, ground, prims, grid, top }
    }

    /// The town's configuration.
    pub fn config(&self) -> &TownConfig {
        &self.config
    }

    /// The ground plane.
    pub fn ground(&self) -> &Ground {
        &self.ground
    }

    /// All primitives.
    pub fn primitives(&self) -> &[Primitive] {
        &self.prims
    }

    /// Height of the highest primitive.
    pub fn top(&self) -> f64 {
        self.top
    }

    /// Material of the ground at `(x, y)`: carriageway, centre marking, sidewalk, or lot.
    pub fn ground_material(&self, x: f64, y: f64) -> Material {
        let c = &self.config;
        let pitch = c.pitch();
        // Offset from the nearest street line of each family, if the point is within the town's streets.
        let line_offset = |v: f64, lines: usize| -> f64 {
            let k = (v / pitch).round().clamp(0.0, lines as f64);
            v - k * pitch
        };
        let half = c.street_m / 2.0;
        let road = half - SIDEWALK_M;
        let span_x = (-half..=c.blocks_x as f64 * pitch + half).contains(&x);
        let span_y = (-half..=c.blocks_y as f64 * pitch + half).contains(&y);
        if !(span_x && span_y) {
            return Material::Lot;
        }
        let dx = line_offset(x, c.blocks_x);
        let dy = line_offset(y, c.blocks_y);
        let (ax, ay) = (dx.abs(), dy.abs());
        if ax >= half && ay >= half {
            return Material::Lot;
        }
        // Dashed centre line (3 m painted in 6 m), not inside crossings.
        let dash = |v: f64| v.rem_euclid(6.0) < 3.0;
        if (ax < 0.075 && ay >= half && dash(y)) || (ay < 0.075 && ax >= half && dash(x)) {
            return Material::Marking;
        }
        if ax.min(ay) < road {
            Material::Asphalt
        } else {
            Material::Sidewalk
        }
    }

    /// Nearest surface along the unit ray `o + t d`, `t` in `(0, t_max]`.
    pub fn cast(&self, o: &Vec3, d: &Vec3, t_max: f64) -> Option<Hit> {
        let ground = self.ground.intersect(o, d, T_EPS, t_max);
        let mut limit = ground.map_or(t_max, |g| g.0);
        if d.z > D_EPS {
            limit = limit.min((self.top - o.z) / d.z);
        }
        if let Some(hit) = self.cast_objects(o, d, limit) {
            return Some(hit);
        }
        ground.map(|(t, normal)| {
            let p = o + d * t;
            let material = self.ground_material(p.x, p.y);
            Hit { t, normal, material, albedo: material.albedo() }
        })
    }

    /// Nearest primitive along the ray with `t <= limit`, walking the grid.
    fn cast_objects(&self, o: &Vec3, d: &Vec3, limit: f64) -> Option<Hit> {
        let g = &self.grid;
        let lo = [g.origin[0], g.origin[1]];
        let hi = [lo[0] + g.nx as f64 * g.cell, lo[1] + g.ny as f64 * g.cell];
        let (oo, dd) = ([o.x, o.y], [d.x, d.y]);
        let (mut t0, mut t1) = (T_EPS, limit);
        for i in 0..2 {
            if dd[i].abs() < D_EPS {
                if oo[i] < lo[i] || oo[i] > hi[i] {
                    return None;
                }
            } else {
                let (ta, tb) = ((lo[i] - oo[i]) / dd[i], (hi[i] - oo[i]) / dd[i]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        if t0 > t1 {
            return None;
        }
        let n = [g.nx, g.ny];
        let mut cell = [0usize; 2];
        let mut step = [0isize; 2];
        let mut t_next = [f64::INFINITY; 2];
        let mut t_delta = [f64::INFINITY; 2];
        for i in 0..2 {
            let p = oo[i] + dd[i] * t0;
            cell[i] = (((p - lo[i]) / g.cell).floor().max(0.0) as usize).min(n[i] - 1);
            if dd[i] > D_EPS {
                step[i] = 1;
                t_next[i] = (lo[i] + (cell[i] + 1) as f64 * g.cell - oo[i]) / dd[i];
                t_delta[i] = g.cell / dd[i];
            } else if dd[i] < -D_EPS {
                step[i] = -1;
                t_next[i] = (lo[i] + cell[i] as f64 * g.cell - oo[i]) / dd[i];
                t_delta[i] = -g.cell / dd[i];
            }
        }
        let mut best_t = limit;
        let mut best: Option<(usize, Vec3)> = None;
        loop {
            for &k in g.cell_items(cell[0], cell[1]) {
                let k = k as usize;
                if let Some((t, normal)) = self.prims[k].shape.intersect(o, d, T_EPS, best_t) {
                    best_t = t;
                    best = Some((k, normal));
                }
            }
            let axis = if t_next[0] < t_next[1] { 0 } else { 1 };
            let t_exit = t_next[axis];
            if (best.is_some() && best_t <= t_exit) || t_exit > t1 {
                break;
            }
            let next = cell[axis] as isize + step[axis];
            if next < 0 || next >= n[axis] as isize {
                break;
            }
            cell[axis] = next as usize;
            t_next[axis] += t_delta[axis];
        }
        best.map(|(k, normal)| {
            let p = &self.prims[k];
            Hit { t: best_t, normal, material: p.material, albedo: p.albedo }
        })
    }

    /// Reference: nearest surface by testing every primitive (for tests of [`World::cast`]).
    pub fn cast_brute_force(&self, o: &Vec3, d: &Vec3, t_max: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut limit = t_max;
        if let Some((t, normal)) = self.ground.intersect(o, d, T_EPS, limit) {
            let p = o + d * t;
            let material = self.ground_material(p.x, p.y);
            best = Some(Hit { t, normal, material, albedo: material.albedo() });
            limit = t;
        }
        for p in &self.prims {
            if let Some((t, normal)) = p.shape.intersect(o, d, T_EPS, limit) {
                best = Some(Hit { t, normal, material: p.material, albedo: p.albedo });
                limit = t;
            }
        }
        best
    }
}

fn push(prims: &mut Vec<Primitive>, shape: Shape, material: Material, albedo: f64) {
    prims.push(Primitive { shape, material, albedo });
}

/// Buildings and walls inside the block along `side`, street furniture and cars outside it.
fn add_side(prims: &mut Vec<Primitive>, rng: &mut Rng, ground: &Ground, side: &Side, max_depth: f64) {
    let yaw = side.yaw();
    let base = |p: [f64; 2]| ground.height(p[0], p[1]);

    // Buildings, with walls or nothing in the gaps.
    let mut a = rng.range(0.0, 3.0);
    while a < side.len - 5.0 {
        let width = rng.range(8.0, 24.0).min(side.len - a);
        if rng.chance(0.18) {
            if rng.chance(0.6) {
                add_wall(prims, rng, ground, side, a, a + width);
            }
        } else {
            let depth = rng.range(8.0, 22.0).min(max_depth);
            let setback = rng.range(0.0, 3.0);
            let c = side.at(a + width / 2.0, -(setback + depth / 2.0));
            let tilt = if rng.chance(0.2) { rng.range(-0.1, 0.1) } else { 0.0 };
            let height = if rng.chance(0.1) { rng.range(25.0, 45.0) } else { rng.range(4.0, 16.0) };
            let g = base(c);
            let b = ZBox::new(c[0], c[1], width / 2.0, depth / 2.0, yaw + tilt, g - 1.0, g + height);
            push(prims, Shape::Box(b), Material::Facade, rng.range(0.15, 0.6));
        }
        let gap = rng.range(0.0, 6.0);
        if gap > 1.5 && rng.chance(0.5) {
            add_wall(prims, rng, ground, side, a + width, (a + width + gap).min(side.len));
        }
        a += width + gap;
    }

    // Street lights on the sidewalk, arm towards the road.
    let mut a = rng.range(5.0, 15.0);
    while a < side.len - 2.0 {
        let c = side.at(a, SIDEWALK_M - 0.5);
        let g = base(c);
        let h = rng.range(5.0, 9.0);
        let pole = Cylinder { center: c, radius: rng.range(0.08, 0.14), z0: g - 0.5, z1: g + h };
        push(prims, Shape::Cylinder(pole), Material::Pole, 0.45);
        let arm_len = rng.range(1.0, 2.0);
        let m = side.at(a, SIDEWALK_M - 0.5 + arm_len / 2.0);
        let arm = ZBox::new(m[0], m[1], 0.08, arm_len / 2.0, yaw, g + h - 0.2, g + h);
        push(prims, Shape::Box(arm), Material::Pole, 0.45);
        a += rng.range(22.0, 34.0);
    }

    // Trees, denser on some streets than on others.
    let density = rng.range(0.0, 0.9);
    let mut a = rng.range(3.0, 10.0);
    while a < side.len - 2.0 {
        if rng.chance(density) {
            let c = side.at(a, 1.4);
            let g = base(c);
            let trunk_h = rng.range(1.8, 3.2);
            let trunk = Cylinder { center: c, radius: rng.range(0.12, 0.25), z0: g - 0.5, z1: g + trunk_h + 0.5 };
            push(prims, Shape::Cylinder(trunk), Material::Trunk, rng.range(0.15, 0.3));
            let (r, rz) = (rng.range(1.2, 2.6), rng.range(1.2, 2.5));
            let crown = Ellipsoid { center: Vec3::new(c[0], c[1], g + trunk_h + 0.7 * rz), radii: Vec3::new(r, r, rz) };
            push(prims, Shape::Ellipsoid(crown), Material::Foliage, rng.range(0.08, 0.2));
        }
        a += rng.range(7.0, 14.0);
    }

    // Parked cars (body and cabin), not within 6 m of the crossings.
    let density = rng.range(0.0, 0.7);
    let mut a = 6.0 + rng.range(0.0, 4.0);
    while a < side.len - 6.0 - 2.3 {
        if rng.chance(density) {
            let c = side.at(a + 2.3, SIDEWALK_M + PARKING_M / 2.0 + rng.range(-0.15, 0.15));
            let g = base(c);
            let heading = yaw + rng.range(-0.035, 0.035) + if rng.chance(0.5) { core::f64::consts::PI } else { 0.0 };
            let albedo = rng.range(0.1, 0.8);
            let body = ZBox::new(c[0], c[1], 2.25, 0.9, heading, g + 0.25, g + 1.0);
            push(prims, Shape::Box(body), Material::Car, albedo);
            let (s, co) = heading.sin_cos();
            let cabin = ZBox::new(c[0] - 0.2 * co, c[1] - 0.2 * s, 1.2, 0.8, heading, g + 1.0, g + rng.range(1.4, 1.6));
            push(prims, Shape::Box(cabin), Material::Car, albedo);
        }
        a += 4.6 + rng.range(0.8, 6.0);
    }
}

/// A wall along the block edge from `a0` to `a1`.
fn add_wall(prims: &mut Vec<Primitive>, rng: &mut Rng, ground: &Ground, side: &Side, a0: f64, a1: f64) {
    if a1 - a0 < 0.5 {
        return;
    }
    let c = side.at((a0 + a1) / 2.0, -0.2);
    let g = ground.height(c[0], c[1]);
    let wall = ZBox::new(c[0], c[1], (a1 - a0) / 2.0, 0.15, side.yaw(), g - 0.5, g + rng.range(1.2, 2.5));
    push(prims, Shape::Box(wall), Material::Wall, rng.range(0.2, 0.4));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn box_axis_aligned_and_rotated() {
        let b = ZBox::new(0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 3.0);
        let o = Vec3::new(-10.0, 0.5, 1.0);
        let (t, n) = b.intersect(&o, &Vec3::x(), 0.0, 100.0).unwrap();
        assert!(close(t, 9.0) && n == Vec3::new(-1.0, 0.0, 0.0));
        // From above onto the roof.
        let (t, n) = b.intersect(&Vec3::new(0.2, 0.3, 10.0), &-Vec3::z(), 0.0, 100.0).unwrap();
        assert!(close(t, 7.0) && close(n.z, 1.0));
        // Misses above, beyond t_max, behind, and from inside.
        assert!(b.intersect(&Vec3::new(-10.0, 0.0, 3.5), &Vec3::x(), 0.0, 100.0).is_none());
        assert!(b.intersect(&o, &Vec3::x(), 0.0, 8.0).is_none());
        assert!(b.intersect(&o, &-Vec3::x(), 0.0, 100.0).is_none());
        assert!(b.intersect(&Vec3::new(0.0, 0.0, 1.0), &Vec3::x(), 1e-6, 100.0).is_none());

        // A unit square turned 45 degrees is the diamond |x| + |y| <= sqrt(2).
        let d = ZBox::new(0.0, 0.0, 1.0, 1.0, core::f64::consts::FRAC_PI_4, 0.0, 1.0);
        let (t, n) = d.intersect(&Vec3::new(-10.0, 0.3, 0.5), &Vec3::x(), 0.0, 100.0).unwrap();
        assert!(close(t, 10.0 - (2f64.sqrt() - 0.3)), "{t}");
        let s = 0.5f64.sqrt();
        assert!((n - Vec3::new(-s, s, 0.0)).norm() < 1e-9, "{n}");
        let f = d.footprint();
        assert!(close(f[2], 2f64.sqrt()) && close(f[1], -(2f64.sqrt())));
    }

    #[test]
    fn cylinder_side_and_caps() {
        let c = Cylinder { center: [1.0, 2.0], radius: 0.5, z0: 0.0, z1: 4.0 };
        let (t, n) = c.intersect(&Vec3::new(-9.0, 2.0, 1.0), &Vec3::x(), 0.0, 100.0).unwrap();
        assert!(close(t, 9.5) && (n - Vec3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        // Grazing at y offset 0.3: x hit at -sqrt(0.25 - 0.09) = -0.4 from the axis.
        let (t, _) = c.intersect(&Vec3::new(-9.0, 2.3, 1.0), &Vec3::x(), 0.0, 100.0).unwrap();
        assert!(close(t, 9.6));
        assert!(c.intersect(&Vec3::new(-9.0, 2.6, 1.0), &Vec3::x(), 0.0, 100.0).is_none());
        assert!(c.intersect(&Vec3::new(-9.0, 2.0, 4.5), &Vec3::x(), 0.0, 100.0).is_none());
        // Straight down onto the top cap.
        let (t, n) = c.intersect(&Vec3::new(1.1, 2.1, 10.0), &-Vec3::z(), 0.0, 100.0).unwrap();
        assert!(close(t, 6.0) && n == Vec3::z());
        // Slanted ray entering through the top.
        let d = Vec3::new(1.0, 0.0, -1.0).normalize();
        let (t, n) = c.intersect(&Vec3::new(0.0, 2.0, 5.0), &d, 0.0, 100.0).unwrap();
        assert!(close(t, 2f64.sqrt()) && n == Vec3::z(), "{t} {n}");
    }

    #[test]
    fn sphere_and_ellipsoid() {
        let s = Ellipsoid { center: Vec3::new(5.0, 0.0, 0.0), radii: Vec3::new(1.0, 1.0, 1.0) };
        let (t, n) = s.intersect(&Vec3::zeros(), &Vec3::x(), 0.0, 100.0).unwrap();
        assert!(close(t, 4.0) && (n + Vec3::x()).norm() < 1e-12);
        assert!(s.intersect(&Vec3::new(0.0, 1.01, 0.0), &Vec3::x(), 0.0, 100.0).is_none());
        let e = Ellipsoid { center: Vec3::new(0.0, 0.0, 5.0), radii: Vec3::new(2.0, 2.0, 1.0) };
        let (t, n) = e.intersect(&Vec3::zeros(), &Vec3::z(), 0.0, 100.0).unwrap();
        assert!(close(t, 4.0) && (n + Vec3::z()).norm() < 1e-12);
        // Normal of x^2/4 + z^2 = 1 at (sqrt 2, 0, sqrt(1/2)) is along (x/4, 0, z).
        let p = Vec3::new(2f64.sqrt(), 0.0, 5.0 + 0.5f64.sqrt());
        let o = p + Vec3::new(3.0, 0.0, 0.0);
        let (t, n) = e.intersect(&o, &-Vec3::x(), 0.0, 100.0).unwrap();
        assert!((t - 3.0).abs() < 1e-6);
        let want = Vec3::new(2f64.sqrt() / 4.0, 0.0, 0.5f64.sqrt()).normalize();
        assert!((n - want).norm() < 1e-4, "{n}");
    }

    #[test]
    fn ground_plane() {
        let g = Ground { z0: 0.0, gx: 0.0, gy: 0.0 };
        let d = Vec3::new(1.0, 0.0, -1.0).normalize();
        let (t, n) = g.intersect(&Vec3::new(0.0, 0.0, 2.0), &d, 0.0, 100.0).unwrap();
        assert!(close(t, 2.0 * 2f64.sqrt()) && n == Vec3::z());
        assert!(g.intersect(&Vec3::new(0.0, 0.0, 2.0), &Vec3::x(), 0.0, 100.0).is_none());
        let s = Ground { z0: 1.0, gx: 0.01, gy: 0.0 };
        let (t, _) = s.intersect(&Vec3::new(100.0, 0.0, 10.0), &-Vec3::z(), 0.0, 100.0).unwrap();
        assert!(close(t, 8.0));
    }

    #[test]
    fn grid_cast_matches_brute_force() {
        let world = World::generate(3, TownConfig::default());
        assert!(world.primitives().len() > 500, "{}", world.primitives().len());
        let mut rng = Rng::new(11);
        let pitch = world.config().pitch();
        let mut hits = 0;
        for _ in 0..4000 {
            // Origins on the streets at sensor height, random directions (some up, most down).
            let o =
                Vec3::new(rng.range(0.0, 4.0) * pitch, pitch * rng.range(1.0, 2.0).floor() + rng.range(-6.0, 6.0), 1.8);
            let az = rng.range(0.0, core::f64::consts::TAU);
            let el = rng.range(-0.5, 0.3);
            let d = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let a = world.cast(&o, &d, 120.0);
            let b = world.cast_brute_force(&o, &d, 120.0);
            match (a, b) {
                (Some(a), Some(b)) => {
                    assert!((a.t - b.t).abs() < 1e-9 && a.material == b.material, "{o} {d}: {a:?} {b:?}");
                    hits += 1;
                }
                (None, None) => {}
                _ => panic!("{o} {d}: {a:?} vs {b:?}"),
            }
        }
        assert!(hits > 2000, "{hits}");
    }

    #[test]
    fn ground_materials_and_determinism() {
        let world = World::generate(1, TownConfig::default());
        let p = world.config().pitch();
        assert_eq!(world.ground_material(p + 1.0, p + 40.0), Material::Asphalt);
        assert_eq!(world.ground_material(p + 8.5, p + 40.0), Material::Sidewalk);
        assert_eq!(world.ground_material(p + 30.0, p + 40.0), Material::Lot);
        assert_eq!(world.ground_material(p, p + 16.0), Material::Marking);
        assert_eq!(world.ground_material(p, p + 13.0), Material::Asphalt);
        assert_eq!(world.ground_material(-500.0, 0.0), Material::Lot);
        let again = World::generate(1, TownConfig::default());
        assert_eq!(world.primitives(), again.primitives());
        assert_ne!(World::generate(2, TownConfig::default()).primitives(), world.primitives());
    }
}
