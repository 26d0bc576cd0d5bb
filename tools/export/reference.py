"""Reference forward path: the authors' BEVPlace pipeline step by step, with OpenCV and PyTorch.

Image (8-bit gray) -> RGB -> ToTensor, ImageNet Normalize, x255 -> per scale a cumulative 5x5 Gaussian
blur -> 25 affine warps with a constant border of 127 -> (x - 127) / 128 -> CNN per warp -> features
sampled at the warped keypoints with grid_sample -> bilinear group CNN -> NetVLAD.
"""

import cv2
import numpy as np
import torch
import torch.nn.functional as F

import geometry


def input_transform(gray):
    """uint8 [H, W] -> float32 [H, W, 3], as ToTensor + Normalize(ImageNet) + x255 compute it."""
    t = torch.from_numpy(np.repeat(gray[None, :, :], 3, axis=0)).float() / 255.0
    mean = torch.from_numpy(geometry.IMAGENET_MEAN)[:, None, None]
    std = torch.from_numpy(geometry.IMAGENET_STD)[:, None, None]
    t = (t - mean) / std
    t = t * 255.0
    return t.permute(1, 2, 0).contiguous().numpy()


def warp_images(gray, variant=None):
    """The 25 network inputs, float32 [3, h, w] each, and the keypoints warped into each of them
    (a geometry.Variant: those of its crop, keypoints and scales)."""
    variant = variant or geometry.Variant()
    top, left = variant.crop_offset(*gray.shape)
    h, w = variant.inner_size(*gray.shape)
    img = input_transform(gray[top : top + h, left : left + w])
    pts = geometry.keypoints(h, w, variant.keypoint_step)
    images, points = [], []
    current = img.copy()
    for warp in geometry.warps(h, w):
        if warp.scale_index > 0 and warp.rotation_index == 0:
            current = cv2.GaussianBlur(current, (5, 5), 1.5)
        if warp.scale_index < variant.first_scale:
            continue
        out = cv2.warpAffine(
            current,
            warp.matrix,
            (warp.width, warp.height),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(geometry.BORDER_VALUE,) * 3,
        )
        images.append((out.transpose(2, 0, 1).astype(np.float32) - 127.0) / 128.0)
        points.append(geometry.warp_points(pts, warp))
    return images, points


def sample_features(image_width, points, feats):
    """Features at keypoints as the authors' interpolate_feats reads them: [n, C]."""
    _, _, h, w = feats.shape
    pool = image_width // w
    p = (torch.from_numpy(points) + 0.5) / pool - 0.5
    grid = p.clone()
    grid[:, 0] = (p[:, 0] - (w - 1) / 2) / ((w - 1) / 2)
    grid[:, 1] = (p[:, 1] - (h - 1) / 2) / ((h - 1) / 2)
    out = F.grid_sample(feats, grid[None, None, :, :], "bilinear", align_corners=False)
    return out[0, :, 0, :].t()


@torch.no_grad()
def forward(net, gray, variant=None):
    """Descriptor and intermediates of one BEV image (uint8 [H, W]); a geometry.Variant computes less.

    Returns a dict with 'warps' (25 x [3, h, w]), 'keypoints' ([25, n, 2]), 'group_features'
    ([n, 32, 5, 5]), 'local_features' ([n, 128]) and 'descriptor' ([8192]), all numpy float32.
    """
    images, points = warp_images(gray, variant)
    sampled = []
    for image, pts in zip(images, points):
        feats = net.cnn(torch.from_numpy(image)[None])
        sampled.append(sample_features(image.shape[2], pts, feats))
    group = torch.stack(sampled, dim=2).reshape(sampled[0].shape[0], 32, -1, 5)
    local = net.group_cnn(group)
    desc = net.netvlad(local)
    return {
        "warps": images,
        "keypoints": np.stack(points),
        "group_features": group.numpy(),
        "local_features": local.numpy(),
        "descriptor": desc.numpy(),
    }


def read_gray(path):
    """An 8-bit BEV PNG as uint8 [H, W] (colour images are converted the way PIL's 'L' does)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        raise ValueError(f"{path}: expected an 8-bit image, got {img.dtype}")
    return img
