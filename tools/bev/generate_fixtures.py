"""Make the BEV fixtures in models/fixtures/bev/ from synthetic clouds of our own (no dataset data).

Each cloud is a seeded scene: a ground plane near z = -1.7 with noise, a few vertical walls, poles (cylinders),
boxes and scattered clutter, plus a few points outside the 25 m crop. It is written as `cloud_N.bin` (KITTI
layout: float32 x, y, z, reflectance) with, for each variant of reference_projection.py, `cloud_N.VARIANT.png`.

Usage: python tools/bev/generate_fixtures.py [OUT_DIR]   (default: models/fixtures/bev)
"""

import os
import sys

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reference_projection import reference_bev  # noqa: E402

SCENES = [(1, 7000), (2, 7000), (3, 4000)]  # (seed, points): under 500 KB in all


def scene(seed, n):
    rng = np.random.default_rng(seed)
    parts = []
    # Ground: 40% of the points, denser near the sensor like a spinning LiDAR.
    g = int(n * 0.4)
    r = 2.0 + rng.exponential(8.0, g)
    a = rng.uniform(-np.pi, np.pi, g)
    parts.append(np.stack([r * np.cos(a), r * np.sin(a), -1.73 + rng.normal(0, 0.03, g)], 1))
    # Walls: vertical planes from z = -1.7 up to a few metres.
    for _ in range(4):
        m = int(n * 0.08)
        p0 = rng.uniform(-22, 22, 2)
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        t = rng.uniform(0, rng.uniform(4, 15), m)
        h = rng.uniform(-1.7, rng.uniform(0.5, 4.0), m)
        parts.append(np.stack([p0[0] + t * d[0], p0[1] + t * d[1], h], 1))
    # Poles: thin vertical cylinders.
    for _ in range(6):
        m = int(n * 0.015)
        c = rng.uniform(-24, 24, 2)
        a = rng.uniform(0, 2 * np.pi, m)
        parts.append(np.stack([c[0] + 0.15 * np.cos(a), c[1] + 0.15 * np.sin(a), rng.uniform(-1.7, 3.0, m)], 1))
    # Boxes (parked cars): points on the surface of axis-aligned boxes.
    for _ in range(3):
        m = int(n * 0.02)
        lo = np.append(rng.uniform(-20, 20, 2), -1.7)
        size = np.array([rng.uniform(3.5, 4.8), rng.uniform(1.6, 2.0), rng.uniform(1.3, 1.6)])
        q = rng.uniform(0, 1, (m, 3))
        face = rng.integers(0, 3, m)
        q[np.arange(m), face] = rng.integers(0, 2, m)
        parts.append(lo + q * size)
    cloud = np.concatenate(parts)
    # Clutter fills the rest, some of it outside the crop.
    rest = n - len(cloud)
    clutter = np.stack([rng.uniform(-30, 30, rest), rng.uniform(-30, 30, rest), rng.uniform(-2, 6, rest)], 1)
    cloud = np.concatenate([cloud, clutter]).astype(np.float32)
    rng.shuffle(cloud)
    refl = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    return np.concatenate([cloud, refl], 1)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..", "models",
                                                             "fixtures", "bev")
    os.makedirs(out, exist_ok=True)
    for i, (seed, n) in enumerate(SCENES):
        cloud = scene(seed, n)
        cloud.astype("<f4").tofile(os.path.join(out, f"cloud_{i}.bin"))
        for variant in ["default", "kitti_published"]:
            cv2.imwrite(os.path.join(out, f"cloud_{i}.{variant}.png"), reference_bev(cloud[:, :3], variant))


if __name__ == "__main__":
    main()
