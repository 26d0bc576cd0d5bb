"""Deterministic reference weights: the BEVPlace architecture initialised from a fixed seed.

Convolutions take He (Kaiming) normal initialisation with zero biases under `torch.manual_seed(seed)`
(PyTorch's default uniform initialisation shrinks the signal through the group CNN until every local
feature is nearly the same, which makes NetVLAD's assignment ill-conditioned). NetVLAD is
initialised the way NetVLAD is: k-means over local features of (our own synthetic) training images,
centroids = cluster centres, assignment weights = alpha * normalised centres with alpha chosen so that
the best cluster gets 100x the weight of the second best on average.
"""

import numpy as np
import torch

import bevnet
import reference
import synth

KMEANS_IMAGES = 12
KMEANS_ITERATIONS = 25


def kmeans(x, k, seed, iterations=KMEANS_ITERATIONS):
    """Plain Lloyd k-means in float64 with a seeded initial choice; returns centres [k, d]."""
    rng = np.random.default_rng(seed)
    centres = x[rng.choice(len(x), k, replace=False)].copy()
    for _ in range(iterations):
        d2 = (x**2).sum(1)[:, None] - 2 * x @ centres.T + (centres**2).sum(1)[None, :]
        label = d2.argmin(1)
        for j in range(k):
            members = x[label == j]
            if len(members):
                centres[j] = members.mean(0)
    return centres


def seeded_net(seed=0, size=151):
    """A BEVPlaceNet with deterministic weights derived from seed."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    net = bevnet.BEVPlaceNet().eval()
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, torch.nn.Conv2d) and module is not net.netvlad.conv:
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                if module.bias is not None:
                    module.bias.zero_()
    feats = [
        reference.forward(net, synth.bev_image(10_000 + seed * 1000 + i, size))["local_features"]
        for i in range(KMEANS_IMAGES)
    ]
    x = np.concatenate(feats).astype(np.float64)
    centres = kmeans(x, bevnet.CLUSTERS, seed)
    unit = centres / np.linalg.norm(centres, axis=1, keepdims=True)
    dots = np.sort(unit @ x.T, axis=0)[::-1]
    alpha = -np.log(0.01) / np.mean(dots[0] - dots[1])
    with torch.no_grad():
        net.netvlad.centroids.copy_(torch.from_numpy(centres.astype(np.float32)))
        net.netvlad.conv.weight.copy_(torch.from_numpy((alpha * unit).astype(np.float32))[:, :, None, None])
    return net
