"""Which projection variant reproduces the published KITTI BEV images? Prints a Markdown table (docs/bev.md).

Reads ../shared/datasets/kitti_scans/00/{000000,000005}.bin and the published kitti_bev/KITTI/00/imgs/*.png at
run time and writes nothing: the shared data must stay out of the repository.

Usage: python tools/bev/ground_study.py [SHARED_DATASETS_DIR]   (needs numpy, opencv; open3d for the o3d rows)
"""

import os
import sys

import numpy as np

SHARED = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared",
                                                            "datasets")
FRAMES = ["000000", "000005"]


def voxel(p, size, origin):
    p64 = p.astype(np.float64)
    if size is None:
        return p64
    if origin == "min_bound":  # open3d voxel_down_sample
        idx = np.floor((p64 - (p64.min(0) - size * 0.5)) / size)
    elif origin == "world64":
        idx = np.floor(p64 / size)
    else:  # "world": PCL VoxelGrid, floor(p * (1 / size)) in float32
        idx = np.floor(p.astype(np.float32) * (np.float32(1) / np.float32(size)))
    _, inv, cnt = np.unique(idx.astype(np.int64), axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    return np.stack([np.bincount(inv, weights=p64[:, k]) / cnt for k in range(3)], 1)


def plane_mask(p, thr):
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(p.astype(np.float64))
    o3d.utility.random.seed(0)
    _, inliers = pc.segment_plane(thr, 3, 1000)
    keep = np.ones(len(p), bool)
    keep[inliers] = False
    return keep


def project(p, crop=25.0, z_min=None, plane=None, size=0.4, origin="min_bound", index="floor", offset=0.0,
            cap=10, min_count=1):
    p = p[(np.abs(p[:, 0]) < crop) & (np.abs(p[:, 1]) < crop) & (np.abs(p[:, 2]) < 25.0)]
    if z_min is not None:
        p = p[p[:, 2] > z_min]
    if plane is not None:
        p = p[plane_mask(p, plane)]
    q = voxel(p, size, origin)
    f = np.floor if index == "floor" else np.trunc
    row = 75 - f((q[:, 0] + offset) / 0.4).astype(np.int64)
    col = 75 - f((q[:, 1] + offset) / 0.4).astype(np.int64)
    ok = (row >= 0) & (row < 151) & (col >= 0) & (col < 151)
    cnt = np.zeros((151, 151), np.int64)
    np.add.at(cnt, (row[ok], col[ok]), 1)
    cnt = np.minimum(cnt, cap)
    cnt[cnt < min_count] = 0
    img = cnt * 10.0
    return np.rint(img / img.max() * 255).astype(np.int64)  # rint: half to even, as cv2.imwrite


VARIANTS = [
    ("published facts (BevParams default)", {}),
    ("height cut z > -1.2", dict(z_min=-1.2)),
    ("height cut z > -1.2, +0.2 m offset", dict(z_min=-1.2, offset=0.2)),
    ("RANSAC plane (d 0.3) removed", dict(plane=0.3)),
    ("RANSAC plane (d 0.4) removed", dict(plane=0.4)),
    ("min count 2 (cells with 1 point zeroed)", dict(min_count=2)),
    ("truncated cell index", dict(index="trunc")),
    ("z > -1.2, truncated", dict(z_min=-1.2, index="trunc")),
    ("z > -1.2, truncated, world voxel 0.4", dict(z_min=-1.2, index="trunc", origin="world")),
    ("z > -1.2, truncated, min-bound voxel 0.3", dict(z_min=-1.2, index="trunc", size=0.3)),
    ("z > -1.2, truncated, no voxel", dict(z_min=-1.2, index="trunc", size=None)),
    ("z > -1.3, truncated, world voxel 0.3", dict(z_min=-1.3, index="trunc", size=0.3, origin="world")),
    ("z > -1.1, truncated, world voxel 0.3", dict(z_min=-1.1, index="trunc", size=0.3, origin="world")),
    ("z > -1.2, floor, world voxel 0.3", dict(z_min=-1.2, size=0.3, origin="world")),
    ("z > -1.2, truncated, world voxel 0.3, crop 30", dict(z_min=-1.2, index="trunc", size=0.3, origin="world",
                                                          crop=30.0)),
    ("z > -1.2, truncated, world voxel 0.3 (f64 index)", dict(z_min=-1.2, index="trunc", size=0.3,
                                                              origin="world64")),
    ("**z > -1.2, truncated, world voxel 0.3 (PCL f32 index)**", dict(z_min=-1.2, index="trunc", size=0.3,
                                                                      origin="world")),
]


def main():
    import cv2

    data = []
    for f in FRAMES:
        p = np.fromfile(f"{SHARED}/kitti_scans/00/{f}.bin", dtype=np.float32).reshape(-1, 4)[:, :3]
        data.append((p, cv2.imread(f"{SHARED}/kitti_bev/KITTI/00/imgs/{f}.png", 0).astype(np.int64)))
    print("| variant | frame 0: IoU / identical / MAE / non-zero (ours, published) | frame 5: same |")
    print("|---|---|---|")
    for name, kw in VARIANTS:
        cols = []
        for p, b in data:
            a = project(p, **kw)
            na, nb = a > 0, b > 0
            both = na & nb
            cols.append(f"{both.sum() / (na | nb).sum():.3f} / {(a == b).sum()}/{a.size} / "
                        f"{np.abs(a[both] - b[both]).mean():.1f} / {na.sum()}, {nb.sum()}")
        print(f"| {name} | " + " | ".join(cols) + " |", flush=True)


if __name__ == "__main__":
    main()
