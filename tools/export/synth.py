"""Synthetic BEV density images of our own, deterministic by seed.

A street scene seen from above at 0.4 m per pixel: building walls along a road, parked cars, poles and
tree crowns, with scattered clutter. Point counts per cell are drawn and then coded the way the BEV
images are: capped at 10, x10, scaled so that the maximum becomes 255.
"""

import numpy as np


def _wall(counts, rng, x0, y0, x1, y1, density):
    steps = int(max(abs(x1 - x0), abs(y1 - y0)) * 2) + 1
    for t in np.linspace(0.0, 1.0, steps):
        r = int(round(y0 + t * (y1 - y0)))
        c = int(round(x0 + t * (x1 - x0)))
        if 0 <= r < counts.shape[0] and 0 <= c < counts.shape[1]:
            counts[r, c] += rng.poisson(density)


def _blob(counts, rng, cx, cy, radius, density):
    h, w = counts.shape
    ys, xs = np.ogrid[:h, :w]
    mask = (xs - cx) ** 2 + (ys - cy) ** 2 <= radius**2
    counts[mask] += rng.poisson(density, size=int(mask.sum()))


def bev_image(seed, size=151):
    """One synthetic BEV image, uint8 [size, size]."""
    rng = np.random.default_rng(seed)
    counts = np.zeros((size, size), np.float64)
    angle = rng.uniform(0, np.pi)
    d = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-d[1], d[0]])
    centre = np.array([size / 2, size / 2]) + rng.normal(0, 5, 2)
    half_road = rng.uniform(8, 20)
    for side in (-1, 1):
        along = -size
        while along < size:
            length = rng.uniform(10, 45)
            setback = half_road + rng.uniform(2, 12)
            depth = rng.uniform(10, 30)
            a = centre + d * along + normal * side * setback
            b = a + d * length
            c = b + normal * side * depth
            for p, q in ((a, b), (b, c), (a, a + normal * side * depth)):
                _wall(counts, rng, p[0], p[1], q[0], q[1], rng.uniform(3, 9))
            along += length + rng.uniform(2, 15)
    for _ in range(rng.integers(3, 12)):
        p = centre + d * rng.uniform(-size, size) + normal * rng.choice([-1, 1]) * (half_road - 2)
        _blob(counts, rng, p[0], p[1], rng.uniform(2, 4), 2.0)
    for _ in range(rng.integers(5, 25)):
        p = rng.uniform(0, size, 2)
        _blob(counts, rng, p[0], p[1], rng.uniform(0.5, 1.5), 6.0)
    for _ in range(rng.integers(2, 10)):
        p = rng.uniform(0, size, 2)
        _blob(counts, rng, p[0], p[1], rng.uniform(3, 7), 0.7)
    clutter = rng.random((size, size)) < 0.01
    counts[clutter] += 1
    coded = np.minimum(counts, 10) * 10
    if coded.max() > 0:
        coded = coded / coded.max() * 255
    return np.round(coded).astype(np.uint8)
