//! A procedural town ([`town`], built of [`shapes`]) and ray casting against it.
//!
//! Ray casting: the ground analytically, everything else through a uniform 2-D grid of
//! primitive indices ([`grid`]) walked cell by cell along the ray's footprint.
//! Frame: x east, y north, z up, metres.

mod grid;
mod shapes;
mod town;

pub(crate) use shapes::{Ground, Vec3};
pub(crate) use town::{Material, Primitive, TownConfig};

use grid::Grid;

/// Ray parameters below this are ignored (self-intersection guard), metres.
const T_EPS: f64 = 1e-6;
/// Direction components below this count as zero.
const D_EPS: f64 = 1e-12;

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray.
    pub(crate) t: f64,
    /// Outward unit normal at the hit.
    pub(crate) normal: Vec3,
    /// Material hit.
    pub(crate) material: Material,
    /// Albedo at the hit (0..1).
    pub(crate) albedo: f64,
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

impl World {
    /// Generates the town of `seed`. Same seed and configuration: the same town, primitive for primitive.
    pub(crate) fn generate(seed: u64, config: TownConfig) -> World {
        let (ground, prims) = town::generate(seed, &config);
        let top = prims.iter().fold(ground.z0, |top, p| top.max(p.shape.top()));
        let grid = Grid::build(&prims, config.cell_m);
        World { config, ground, prims, grid, top }
    }

    /// The town's configuration.
    pub(crate) fn config(&self) -> &TownConfig {
        &self.config
    }

    /// The ground plane.
    pub(crate) fn ground(&self) -> &Ground {
        &self.ground
    }

    /// All primitives.
    pub fn primitives(&self) -> &[Primitive] {
        &self.prims
    }

    /// Material of the ground at `(x, y)`: carriageway, centre marking, sidewalk, or lot.
    pub(crate) fn ground_material(&self, x: f64, y: f64) -> Material {
        self.config.ground_material(x, y)
    }

    /// Nearest surface along the unit ray `o + t d`, `t` in `(0, t_max]`.
    pub(crate) fn cast(&self, o: &Vec3, d: &Vec3, t_max: f64) -> Option<Hit> {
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
        let mut best_t = limit;
        let mut best: Option<(usize, Vec3)> = None;
        self.grid.walk(o, d, T_EPS, limit, |items, t_exit| {
            for &k in items {
                let k = k as usize;
                if let Some((t, normal)) = self.prims[k].shape.intersect(o, d, T_EPS, best_t) {
                    best_t = t;
                    best = Some((k, normal));
                }
            }
            best.is_some() && best_t <= t_exit
        });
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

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
