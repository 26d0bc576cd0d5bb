"""Deterministic reference weights: the BEVPlace architecture initialised from a fixed seed.

Convolutions take He (Kaiming) normal initialisation with zero biases under `torch.manual_seed(seed)`
(PyTorch's default uniform initialisation shrinks the signal through the group CNN until every local
feature is nearly the same, which makes NetVLAD's assignment ill-conditioned). NetVLAD is
initialised the way NetVLAD is: k-means over local features of (our own synthetic) training images,
centroids = cluster centres, assignment weights = alpha * normalised centres with alpha chosen so that
the best cluster gets 100x the weight of the second best on average.

Reproducible across CPUs (maps record the committed models' sha256). In float32 the local features
differ between CPUs by ~1e-6 (PyTorch's oneDNN and MKL kernels differ per SIMD width), which flips
k-means assignments: on an AVX2 CPU the weights moved by up to 1.1. So NetVLAD's initialisation is
computed in float64 (local64.py: float64 preprocessing, a float64 copy of the net), k-means is Lloyd's
in float64 from a seeded choice of initial centres, near ties of an assignment and every centre are
decided by math.fsum over element-wise terms (the same on every CPU), and the result is rounded to
float32 once. What the CPU still changes is the float64 rounding inside the CNNs (up to 9.1e-16 of a
row's scale under emulated AVX2 and SSE4 CPUs); init_margins says how far a seed is from letting that
show, and test_seeded.py keeps seed 0 10x above 1e-15 and reruns its initialisation under emulated CPUs.
The He-normal draws are torch's float32 normal_: the same with its AVX2 and AVX-512 kernels, off in
the last bits with its non-vectorised one (ATEN_CPU_CAPABILITY=default, as on x86-64 without AVX2;
aarch64 not checked), where the committed weights are not reproduced.
"""

import functools
import math

import numpy as np
import torch

import bevnet
import local64
import synth

KMEANS_IMAGES = 12
KMEANS_ITERATIONS = 25
# Assignments whose best two squared distances are closer than this are recomputed exactly.
NEAR_TIE = 1e-9


def exact_sq_distances(x, centres):
    """Squared distances [k] of one point to every centre: element-wise squares summed by math.fsum
    (correctly rounded, so the same on every CPU)."""
    return np.array([math.fsum(d * d for d in x - c) for c in centres])


def assign(x, centres):
    """(nearest centre per point, smallest gap between a point's best two squared distances).

    The distances come from one matrix product; points with a near tie are decided exactly."""
    d2 = (x**2).sum(1)[:, None] - 2 * x @ centres.T + (centres**2).sum(1)[None, :]
    label = d2.argmin(1)
    best2 = np.partition(d2, 1, axis=1)[:, :2]
    gap = best2[:, 1] - best2[:, 0]
    for i in np.flatnonzero(gap < NEAR_TIE):
        label[i] = exact_sq_distances(x[i], centres).argmin()
    return label, float(gap.min())


def kmeans(x, k, seed, iterations=KMEANS_ITERATIONS):
    """Lloyd k-means in float64 from a seeded choice of k points: (centres [k, d], smallest gap
    between a point's best two squared distances over all iterations)."""
    rng = np.random.default_rng(seed)
    centres = x[rng.choice(len(x), k, replace=False)].copy()
    smallest = math.inf
    for _ in range(iterations):
        label, gap = assign(x, centres)
        smallest = min(smallest, gap)
        for j in range(k):
            members = x[label == j]
            if len(members):
                centres[j] = [math.fsum(col) / len(members) for col in members.T.tolist()]
    return centres, smallest


def rounding_margin(values):
    """Smallest distance of float64 values [rows, d] to a float32 rounding boundary, relative to the
    largest magnitude in their row (the scale of the float64 rounding that computed them)."""
    v = np.asarray(values, np.float64)
    f = v.astype(np.float32)
    lo = (f.astype(np.float64) + np.nextafter(f, -np.inf).astype(np.float64)) / 2
    hi = (f.astype(np.float64) + np.nextafter(f, np.inf).astype(np.float64)) / 2
    return float((np.minimum(v - lo, hi - v) / np.abs(v).max(1, keepdims=True)).min())


def he_normal_net(seed):
    """A BEVPlaceNet with He-normal convolutions from torch.manual_seed(seed); NetVLAD not yet set."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    net = bevnet.BEVPlaceNet().eval()
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, torch.nn.Conv2d) and module is not net.netvlad.conv:
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                if module.bias is not None:
                    module.bias.zero_()
    return net


def netvlad_init(net, seed, size):
    """NetVLAD's initialisation from net's convolutions, float64: (centres [64, 128], assignment
    weights [64, 128], margins as init_margins gives them)."""
    images = [synth.bev_image(10_000 + seed * 1000 + i, size) for i in range(KMEANS_IMAGES)]
    x = np.concatenate([local64.local_features(net, img) for img in images])
    centres, tie = kmeans(x, bevnet.CLUSTERS, seed)
    unit = centres / np.array([math.sqrt(math.fsum(c * c)) for c in centres])[:, None]
    dots = np.sort(unit @ x.T, axis=0)[::-1]
    alpha = -math.log(0.01) / (math.fsum(dots[0] - dots[1]) / x.shape[0])
    weights = alpha * unit
    return centres, weights, {"kmeans_tie": tie, "rounding": min(rounding_margin(centres), rounding_margin(weights))}


@functools.cache
def _seeded_init(seed, size):
    centres, weights, margins = netvlad_init(he_normal_net(seed), seed, size)
    centres, weights = centres.astype(np.float32), weights.astype(np.float32)
    centres.flags.writeable = weights.flags.writeable = False
    return centres, weights, margins


def init_margins(seed=0, size=151):
    """How far seed's NetVLAD initialisation is from depending on float64 rounding: 'kmeans_tie' (the
    smallest gap between a point's best two squared distances, any iteration) and 'rounding' (the
    smallest distance of a weight to a float32 rounding boundary, relative to its row's scale)."""
    return dict(_seeded_init(seed, size)[2])


def seeded_net(seed=0, size=151):
    """A BEVPlaceNet with deterministic weights derived from seed (NetVLAD's computed once per process)."""
    net = he_normal_net(seed)
    centres, weights, _ = _seeded_init(seed, size)
    with torch.no_grad():
        net.netvlad.centroids.copy_(torch.tensor(centres))
        net.netvlad.conv.weight.copy_(torch.tensor(weights)[:, :, None, None])
    return net
