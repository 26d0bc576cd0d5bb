//! Voxel hashing for the point odometry: the local map (a few points per voxel, around the sensor)
//! and the voxel downsampling of a scan. Both are sized at construction and refuse to grow, so a
//! scan allocates nothing.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::{Isometry3, Point3};

/// Integer coordinates of a voxel.
pub(crate) type VoxelKey = [i32; 3];

/// The voxel of `p` for voxels of side `voxel_m`.
pub(crate) fn key_of(p: &Point3<f64>, voxel_m: f64) -> VoxelKey {
    [(p.x / voxel_m).floor() as i32, (p.y / voxel_m).floor() as i32, (p.z / voxel_m).floor() as i32]
}

/// A multiplicative hash of the three coordinates (the standard spatial hash's primes); the
/// default SipHash is several times slower and buys nothing here.
#[derive(Default, Clone, Copy)]
pub(crate) struct KeyHasher(u64);

impl KeyHasher {
    fn mix(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(21) ^ v).wrapping_mul(0x9e_37_79_b9_7f_4a_7c_15);
    }
}

impl Hasher for KeyHasher {
    /// The high half folded into the low one: hashbrown takes its bucket from the low bits.
    fn finish(&self) -> u64 {
        self.0 ^ (self.0 >> 29)
    }

    /// A key's coordinates arrive as one byte slice: taken four bytes at a time.
    fn write(&mut self, bytes: &[u8]) {
        let mut words = bytes.chunks_exact(4);
        for w in &mut words {
            self.mix(u64::from(u32::from_le_bytes([w[0], w[1], w[2], w[3]])));
        }
        for b in words.remainder() {
            self.mix(u64::from(*b));
        }
    }

    fn write_i32(&mut self, v: i32) {
        self.mix(u64::from(v as u32));
    }

    fn write_usize(&mut self, _len: usize) {}
}

type Build = BuildHasherDefault<KeyHasher>;

/// Points kept per voxel of the local map.
pub(crate) const POINTS_PER_VOXEL: usize = 20;

/// The local map: up to [`POINTS_PER_VOXEL`] points in each voxel, at least `spacing` apart, in
/// a fixed arena of `capacity` voxels; voxels beyond `max_distance_m` of the sensor are dropped.
pub(crate) struct VoxelMap {
    voxel_m: f64,
    max_distance_m: f64,
    /// Smallest distance between two points of a voxel (m).
    spacing_m: f32,
    index: HashMap<VoxelKey, u32, Build>,
    /// Each slot's points (`POINTS_PER_VOXEL` from `slot * POINTS_PER_VOXEL`) and how many of them
    /// are in use. Both are allocated zeroed, untouched: only the voxels in use become resident.
    points: Vec<[f32; 3]>,
    lens: Vec<u8>,
    free: Vec<u32>,
    /// Points offered to a full arena (not stored).
    pub(crate) refused: u64,
}

impl VoxelMap {
    /// An empty map of voxels of `voxel_m`, holding at most `capacity` voxels.
    pub(crate) fn new(voxel_m: f64, max_distance_m: f64, capacity: usize) -> Self {
        VoxelMap {
            voxel_m,
            max_distance_m,
            spacing_m: (voxel_m / (POINTS_PER_VOXEL as f64).sqrt()) as f32,
            index: HashMap::with_capacity_and_hasher(capacity, Build::default()),
            points: vec![[0.0; 3]; capacity * POINTS_PER_VOXEL],
            lens: vec![0; capacity],
            free: (0..capacity as u32).rev().collect(),
            refused: 0,
        }
    }

    /// Remove every voxel.
    pub(crate) fn clear(&mut self) {
        self.index.clear();
        self.free.clear();
        self.free.extend((0..self.lens.len() as u32).rev());
    }

    /// Occupied voxels.
    pub(crate) fn len(&self) -> usize {
        self.index.len()
    }

    /// Add `points` (sensor frame) seen from `pose`, then drop the voxels too far from it.
    pub(crate) fn update(&mut self, points: impl IntoIterator<Item = Point3<f32>>, pose: &Isometry3<f64>) {
        for p in points {
            let q = pose * p.cast::<f64>();
            self.add(&q);
        }
        let origin = pose.translation.vector;
        let max2 = self.max_distance_m * self.max_distance_m;
        let (points, lens, free) = (&self.points, &mut self.lens, &mut self.free);
        self.index.retain(|_, slot| {
            let first = points[*slot as usize * POINTS_PER_VOXEL];
            let d = nalgebra::Vector3::new(f64::from(first[0]), f64::from(first[1]), f64::from(first[2])) - origin;
            let keep = d.norm_squared() <= max2;
            if !keep {
                lens[*slot as usize] = 0;
                free.push(*slot);
            }
            keep
        });
    }

    /// The points in use of slot `slot`.
    fn slot(&self, slot: u32) -> &[[f32; 3]] {
        let start = slot as usize * POINTS_PER_VOXEL;
        &self.points[start..start + usize::from(self.lens[slot as usize])]
    }

    fn add(&mut self, q: &Point3<f64>) {
        let key = key_of(q, self.voxel_m);
        let point = [q.x as f32, q.y as f32, q.z as f32];
        match self.index.get(&key) {
            Some(&slot) => {
                let len = usize::from(self.lens[slot as usize]);
                let spacing2 = self.spacing_m * self.spacing_m;
                let crowded = self.slot(slot).iter().any(|m| distance2(m, &point) < spacing2);
                if len < POINTS_PER_VOXEL && !crowded {
                    self.points[slot as usize * POINTS_PER_VOXEL + len] = point;
                    self.lens[slot as usize] += 1;
                }
            }
            None => match self.free.pop() {
                Some(slot) => {
                    self.points[slot as usize * POINTS_PER_VOXEL] = point;
                    self.lens[slot as usize] = 1;
                    self.index.insert(key, slot);
                }
                None => self.refused += 1,
            },
        }
    }

    /// The map point nearest to `q` within `max_distance_m`, and its squared distance, among the
    /// 27 voxels around `q`'s own (KISS-ICP's neighbourhood). `q`'s voxel is searched first; a
    /// neighbour is looked up only when its box is nearer than the best point so far.
    pub(crate) fn nearest(&self, q: &Point3<f64>, max_distance_m: f64) -> Option<([f32; 3], f32)> {
        let k = key_of(q, self.voxel_m);
        let target = [q.x as f32, q.y as f32, q.z as f32];
        let mut best: Option<([f32; 3], f32)> = None;
        let mut best2 = (max_distance_m * max_distance_m) as f32;
        let mut search = |key: &VoxelKey, best2: &mut f32| {
            let Some(&slot) = self.index.get(key) else { return };
            for m in self.slot(slot) {
                let d2 = distance2(m, &target);
                if d2 <= *best2 {
                    *best2 = d2;
                    best = Some((*m, d2));
                }
            }
        };
        search(&k, &mut best2);
        // Distance from q to the faces of its voxel, below and above on each axis.
        let v = self.voxel_m;
        let gaps = [0, 1, 2].map(|a| {
            let low = f64::from(k[a]) * v;
            let c = [q.x, q.y, q.z][a];
            [((c - low) as f32).powi(2), ((low + v - c) as f32).powi(2)]
        });
        for dx in -1i32..=1 {
            for dy in -1i32..=1 {
                for dz in -1i32..=1 {
                    if dx == 0 && dy == 0 && dz == 0 {
                        continue;
                    }
                    let gap = |a: usize, d: i32| match d {
                        -1 => gaps[a][0],
                        1 => gaps[a][1],
                        _ => 0.0,
                    };
                    if gap(0, dx) + gap(1, dy) + gap(2, dz) > best2 {
                        continue;
                    }
                    search(&[k[0] + dx, k[1] + dy, k[2] + dz], &mut best2);
                }
            }
        }
        best
    }
}

fn distance2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

/// Voxel downsampling: the first point of each voxel is kept (as KISS-ICP does), in order.
pub(crate) struct Downsampler {
    seen: HashSet<VoxelKey, Build>,
}

impl Downsampler {
    /// A downsampler for clouds of at most `capacity` points.
    pub(crate) fn new(capacity: usize) -> Self {
        Downsampler { seen: HashSet::with_capacity_and_hasher(capacity, Build::default()) }
    }

    /// Keep in `items` (in place) the first of each voxel of side `voxel_m`, `position` giving
    /// each item's point.
    pub(crate) fn downsample<T>(&mut self, items: &mut Vec<T>, voxel_m: f64, position: impl Fn(&T) -> Point3<f32>) {
        self.seen.clear();
        let seen = &mut self.seen;
        let capacity = seen.capacity();
        items.retain(|item| seen.len() < capacity && seen.insert(key_of(&position(item).cast::<f64>(), voxel_m)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_finds_the_closest_point_in_the_neighbouring_voxels() {
        let mut map = VoxelMap::new(1.0, 100.0, 16);
        let pts = [Point3::new(0.2f32, 0.2, 0.2), Point3::new(1.1, 0.2, 0.2), Point3::new(5.0, 5.0, 5.0)];
        map.update(pts.iter().copied(), &Isometry3::identity());
        assert_eq!(map.len(), 3);
        let (p, d2) = map.nearest(&Point3::new(0.9, 0.2, 0.2), 1.0).expect("a neighbour");
        assert_eq!(p, [1.1, 0.2, 0.2]);
        assert!((d2 - 0.04).abs() < 1e-5);
        assert!(map.nearest(&Point3::new(0.9, 0.2, 0.2), 0.1).is_none(), "nothing within 0.1 m");
        assert!(map.nearest(&Point3::new(3.0, 3.0, 3.0), 10.0).is_none(), "two voxels away is not searched");
    }

    #[test]
    fn a_full_arena_refuses_new_voxels_and_far_voxels_are_dropped() {
        let mut map = VoxelMap::new(1.0, 10.0, 2);
        let pts = [Point3::new(0.5f32, 0.5, 0.5), Point3::new(2.5, 0.5, 0.5), Point3::new(4.5, 0.5, 0.5)];
        map.update(pts.iter().copied(), &Isometry3::identity());
        assert_eq!((map.len(), map.refused), (2, 1));
        map.update([], &Isometry3::translation(20.0, 0.0, 0.0));
        assert_eq!(map.len(), 0, "every voxel is more than 10 m from the new pose");
        map.update(pts[2..].iter().copied(), &Isometry3::identity());
        assert_eq!(map.len(), 1, "freed slots are reused");
    }

    #[test]
    fn a_voxel_keeps_points_spaced_and_bounded() {
        let mut map = VoxelMap::new(1.0, 100.0, 4);
        let pts: Vec<Point3<f32>> = (0..100).map(|i| Point3::new(0.01 * (i % 10) as f32 * 9.0, 0.5, 0.5)).collect();
        map.update(pts.iter().copied(), &Isometry3::identity());
        let (_, d2) = map.nearest(&Point3::new(0.45, 0.5, 0.5), 1.0).expect("points");
        assert!(d2 < 0.1 * 0.1, "{d2}: points 0.22 m apart are kept");
        let stored = map.lens.iter().map(|&n| usize::from(n)).sum::<usize>();
        assert!((4..=POINTS_PER_VOXEL).contains(&stored), "{stored}");
    }

    #[test]
    fn downsampling_keeps_the_first_point_per_voxel() {
        let mut d = Downsampler::new(8);
        let mut pts = vec![
            (Point3::new(0.1f32, 0.1, 0.1), 0u8),
            (Point3::new(0.2, 0.2, 0.2), 1),
            (Point3::new(1.5, 0.1, 0.1), 2),
            (Point3::new(-0.1, 0.1, 0.1), 3),
        ];
        d.downsample(&mut pts, 1.0, |(p, _)| *p);
        assert_eq!(pts.iter().map(|p| p.1).collect::<Vec<_>>(), vec![0, 2, 3]);
    }
}
