"""Local features in float64, for the seeded NetVLAD initialisation (seeded.py).

The reference path's maths (reference.py) with every step in float64: the input transform, the
cumulative 5x5 Gaussian blur (reflect-101 border, as cv2's default) and the 25 warps are numpy
element-wise operations with each sum written out term by term, the warps and the keypoint sampling
read geometry.py's bilinear tables (the export graph's), and the CNNs run on a float64 copy of the net.
Element-wise float64 operations round the same way on every CPU; the CNNs' reductions leave rounding
of ~1e-15 of the values' scale that depends on the CPU (seeded.py: why it does not reach the weights).
"""

import copy

import numpy as np
import torch

import geometry


def input_transform(gray):
    """uint8 [H, W] -> float64 [3, H, W]: ToTensor, ImageNet Normalize and x255."""
    mean = geometry.IMAGENET_MEAN.astype(np.float64)[:, None, None]
    std = geometry.IMAGENET_STD.astype(np.float64)[:, None, None]
    return (gray.astype(np.float64)[None] / 255.0 - mean) / std * 255.0


def gaussian_blur(img):
    """cv2.GaussianBlur(img, (5, 5), 1.5) of [C, H, W] in float64 (separable, reflect-101 border)."""
    x = np.arange(5, dtype=np.float64) - 2.0
    k = np.exp(-(x**2) / (2 * 1.5**2))
    k = k / (k[0] + k[1] + k[2] + k[3] + k[4])
    h, w = img.shape[1:]
    rows = np.pad(img, ((0, 0), (0, 0), (2, 2)), mode="reflect")
    rows = k[0] * rows[:, :, 0:w] + k[1] * rows[:, :, 1 : w + 1] + k[2] * rows[:, :, 2 : w + 2] + \
        k[3] * rows[:, :, 3 : w + 3] + k[4] * rows[:, :, 4 : w + 4]
    cols = np.pad(rows, ((0, 0), (2, 2), (0, 0)), mode="reflect")
    return k[0] * cols[:, 0:h] + k[1] * cols[:, 1 : h + 1] + k[2] * cols[:, 2 : h + 2] + \
        k[3] * cols[:, 3 : h + 3] + k[4] * cols[:, 4 : h + 4]


def gather4(flat, index, weight):
    """sum over the 4 bilinear neighbours of weight * flat[..., index], in that order."""
    out = weight[0] * flat[..., index[0]]
    for k in range(1, 4):
        out = out + weight[k] * flat[..., index[k]]
    return out


def warp(img, w):
    """cv2.warpAffine (bilinear, constant border of 127) of [C, H, W] by geometry.Warp w, float64."""
    c, h, width = img.shape
    index, weight = geometry.warp_table(w, h, width)
    inside = weight[0] + weight[1] + weight[2] + weight[3]
    out = gather4(img.reshape(c, -1), index, weight) + geometry.BORDER_VALUE * (1.0 - inside)
    return out.reshape(c, w.height, w.width)


@torch.no_grad()
def local_features(net, gray):
    """float64 [n, 128] local features of one BEV image (uint8 [H, W]); net is left unchanged."""
    net64 = copy.deepcopy(net).double()
    h, w = gray.shape
    pts = geometry.keypoints(h, w)
    current = input_transform(gray)
    sampled = []
    for wp in geometry.warps(h, w):
        if wp.scale_index > 0 and wp.rotation_index == 0:
            current = gaussian_blur(current)
        image = (warp(current, wp) - 127.0) / 128.0
        feats = net64.cnn(torch.from_numpy(image)[None])[0].numpy()
        fh, fw = feats.shape[1:]
        ix, iy = geometry.feature_sample_coordinates(geometry.warp_points(pts, wp), wp, fh, fw)
        index, weight = geometry.bilinear_table(ix, iy, fw, fh)
        sampled.append(gather4(feats.reshape(feats.shape[0], -1), index, weight).T)  # [n, 32]
    group = torch.from_numpy(np.stack(sampled, axis=2).reshape(len(pts), -1, 5, 5))
    return net64.group_cnn(group).numpy()
