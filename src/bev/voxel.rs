//! Voxel downsampling: one point per occupied voxel, at the mean of its points (open3d's `voxel_down_sample`,
//! or PCL's `VoxelGrid` with a world-aligned grid), with buffers reused across calls.

use serde::{Deserialize, Serialize};

/// Where the voxel grid starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoxelOrigin {
    /// open3d: the grid starts half a voxel below the cloud's minimum bound, so voxel index =
    /// `floor((p - (min - size / 2)) / size)` per axis, in f64.
    #[default]
    MinBound,
    /// PCL `VoxelGrid`: the grid is aligned to the world origin, voxel index = `floor(p * (1 / size))` per axis,
    /// computed in f32 as PCL does (it decides a few points on voxel boundaries; see docs/bev.md).
    World,
}

/// Reusable voxel downsampler: sorts voxel keys in a preallocated buffer (no hash map), so after the buffers
/// have grown to the largest cloud seen a call allocates nothing.
#[derive(Debug, Clone, Default)]
pub(crate) struct VoxelDownsampler {
    /// (voxel index, point index); sorted, so points of a voxel are summed in input order, as open3d does.
    keys: Vec<([i32; 3], u32)>,
    centroids: Vec<[f64; 3]>,
}

impl VoxelDownsampler {
    /// A downsampler whose buffers hold `points` points without growing.
    pub(crate) fn with_capacity(points: usize) -> Self {
        VoxelDownsampler { keys: Vec::with_capacity(points), centroids: Vec::with_capacity(points) }
    }

    /// The mean of the points of each occupied voxel of edge `size` (> 0), in ascending voxel-index order.
    /// Non-finite points must be removed beforehand (they would poison the minimum bound).
    pub(crate) fn downsample(&mut self, points: &[[f64; 3]], size: f64, origin: VoxelOrigin) -> &[[f64; 3]] {
        self.keys.clear();
        self.centroids.clear();
        if points.is_empty() {
            return &self.centroids;
        }
        if origin == VoxelOrigin::World {
            let inverse = 1.0f32 / size as f32;
            for (i, p) in points.iter().enumerate() {
                // The points came from f32, so `as f32` is exact; `as i32` saturates.
                let key = [0, 1, 2].map(|k| ((p[k] as f32) * inverse).floor() as i32);
                self.keys.push((key, i as u32));
            }
        } else {
            let mut min = points[0];
            for p in points {
                for k in 0..3 {
                    min[k] = min[k].min(p[k]);
                }
            }
            let base = min.map(|m| m - size * 0.5);
            for (i, p) in points.iter().enumerate() {
                // `as i32` saturates; only absurd sizes (more than 2^31 voxels across) would merge voxels.
                let key = [0, 1, 2].map(|k| ((p[k] - base[k]) / size).floor() as i32);
                self.keys.push((key, i as u32));
            }
        }
        // Unstable sort on (key, index) pairs gives the same order as a stable sort by key.
        self.keys.sort_unstable();
        let mut start = 0;
        while start < self.keys.len() {
            let key = self.keys[start].0;
            let mut end = start;
            let mut sum = [0.0f64; 3];
            while end < self.keys.len() && self.keys[end].0 == key {
                let p = points[self.keys[end].1 as usize];
                for k in 0..3 {
                    sum[k] += p[k];
                }
                end += 1;
            }
            let n = (end - start) as f64;
            self.centroids.push(sum.map(|s| s / n));
            start = end;
        }
        &self.centroids
    }

    /// The buffers' capacity in points (grows only when a larger cloud comes).
    #[cfg(test)]
    pub fn capacity(&self) -> usize {
        self.keys.capacity().min(self.centroids.capacity())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_bound_grid_starts_half_a_voxel_below_the_minimum() {
        // Minimum 0: voxel boundaries at -0.2, 0.2, 0.6, ... So 0 and 0.1 share a voxel, 0.25 is alone.
        let pts = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.25, 0.0, 0.0]];
        let mut v = VoxelDownsampler::with_capacity(4);
        let out = v.downsample(&pts, 0.4, VoxelOrigin::MinBound).to_vec();
        assert_eq!(out, vec![[0.05, 0.0, 0.0], [0.25, 0.0, 0.0]]);
        // World-aligned grid: boundaries at 0, 0.4: all three share a voxel.
        let out = v.downsample(&pts, 0.4, VoxelOrigin::World).to_vec();
        assert_eq!(out.len(), 1);
        assert!((out[0][0] - 0.35 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn empty_and_negative_coordinates() {
        let mut v = VoxelDownsampler::default();
        assert!(v.downsample(&[], 0.4, VoxelOrigin::MinBound).is_empty());
        // World grid floors: -0.1 and 0.1 are in different voxels.
        let pts = [[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0]];
        assert_eq!(v.downsample(&pts, 0.4, VoxelOrigin::World).len(), 2);
    }

    #[test]
    fn buffers_do_not_grow_after_warm_up() {
        let pts: Vec<[f64; 3]> = (0..100).map(|i| [i as f64 * 0.1, 0.0, 0.0]).collect();
        let mut v = VoxelDownsampler::with_capacity(100);
        let cap = v.capacity();
        v.downsample(&pts, 0.4, VoxelOrigin::MinBound);
        let ptr = v.keys.as_ptr();
        v.downsample(&pts, 0.4, VoxelOrigin::MinBound);
        assert_eq!(v.capacity(), cap);
        assert_eq!(v.keys.as_ptr(), ptr);
    }
}
