"""Independent reference for src/bev/projection.rs: the BEV projection written with open3d and numpy.

Two variants, named as in `BevParams`:
- `default`: the published facts. Crop |x|, |y|, |z| < 25 m; open3d `voxel_down_sample(0.4)`; 0.4 m cells,
  row = 75 - floor(x / 0.4), column = 75 - floor(y / 0.4); count capped at 10; x10; / max * 255.
- `kitti_published`: the variant that reproduces the published KITTI images (docs/bev.md): crop as above, keep
  z > -1.2, 0.3 m voxel grid aligned to the world origin, indexed in float32 as PCL's VoxelGrid does (mean per
  voxel, numpy), cells by truncation
  (Python `int()`), then as above.

The image is written with cv2.imwrite of the float64 array, as the authors' generator does (OpenCV rounds half
to even).

Usage: python reference_projection.py CLOUD.bin OUT.png [--variant default|kitti_published]
"""

import argparse

import cv2
import numpy as np


def load_bin(path):
    """x, y, z (float32, N x 3) of a KITTI velodyne .bin."""
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3]


def crop(points, half=25.0):
    points = points[np.all(np.isfinite(points), axis=1)]
    keep = (np.abs(points[:, 0]) < half) & (np.abs(points[:, 1]) < half) & (np.abs(points[:, 2]) < half)
    return points[keep]


def voxel_open3d(points, size):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points.astype(np.float64))
    return np.asarray(cloud.voxel_down_sample(voxel_size=size).points)


def voxel_world(points, size):
    """Mean per voxel of a grid aligned to the origin, indexed as PCL's VoxelGrid does: floor(p * (1 / size)) in
    float32."""
    p = points.astype(np.float64)
    if len(p) == 0:
        return p
    idx = np.floor(points.astype(np.float32) * (np.float32(1.0) / np.float32(size))).astype(np.int64)
    _, inverse, counts = np.unique(idx, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    return np.stack([np.bincount(inverse, weights=p[:, k]) / counts for k in range(3)], axis=1)


def to_image(points, index, cell=0.4, half_cells=75, cap=10, scale=10):
    side = 2 * half_cells + 1
    counts = np.zeros((side, side), dtype=np.int64)
    for x, y in points[:, :2]:
        row = half_cells - int(index(x / cell))
        col = half_cells - int(index(y / cell))
        if 0 <= row < side and 0 <= col < side and counts[row, col] < cap:
            counts[row, col] += 1
    image = np.minimum(counts * scale, 255)
    if image.max() == 0:
        return image.astype(np.float64)
    return image / image.max() * 255


def reference_bev(points, variant="default"):
    """The float64 BEV image (before rounding) of float32 points N x 3."""
    points = crop(points)
    if variant == "default":
        return to_image(voxel_open3d(points, 0.4), np.floor)
    if variant == "kitti_published":
        points = points[points[:, 2] > -1.2]
        return to_image(voxel_world(points, 0.3), np.trunc)
    raise ValueError(f"unknown variant {variant}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cloud")
    parser.add_argument("out")
    parser.add_argument("--variant", default="default", choices=["default", "kitti_published"])
    args = parser.parse_args()
    cv2.imwrite(args.out, reference_bev(load_bin(args.cloud), args.variant))


if __name__ == "__main__":
    main()
