"""Fixed geometry of the BEVPlace group transform: warp matrices, output sizes, keypoints and
bilinear sampling tables.

Everything here depends only on the image size, never on the image content, so the exporter turns it
into constant tensors of the ONNX graph.
"""

from dataclasses import dataclass

import numpy as np

SCALES = [0.5**i for i in range(5)]
ROTATIONS_DEG = [-90.0 + 45.0 * i for i in range(5)]
KEYPOINT_STEP = 5
BORDER_VALUE = 127.0
# ImageNet mean/std of the authors' input transform (ToTensor, Normalize, then x255).
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclass(frozen=True)
class Variant:
    """A cheaper computation than the paper's, with the same weights, input and output: keypoints
    every `keypoint_step` pixels, only the centre `crop` x `crop` pixels of the image (None: all),
    and the warps of the scales from index `first_scale` on (the finest scales are the costliest)."""

    keypoint_step: int = KEYPOINT_STEP
    crop: int | None = None
    first_scale: int = 0

    def is_paper(self):
        return self == Variant()

    def validate(self, height, width):
        if not 2 <= self.keypoint_step <= 20:
            raise ValueError("keypoint step must be 2 to 20 pixels")
        if self.crop is not None and not 32 <= self.crop <= min(height, width):
            raise ValueError(f"crop must be 32 to {min(height, width)} pixels")
        if not 0 <= self.first_scale < len(SCALES) - 1:
            raise ValueError(f"first scale must be 0 to {len(SCALES) - 2}")

    def inner_size(self, height, width):
        """The size the network sees."""
        return (height, width) if self.crop is None else (self.crop, self.crop)

    def crop_offset(self, height, width):
        """Top-left (row, column) of the centre crop."""
        h, w = self.inner_size(height, width)
        return (height - h) // 2, (width - w) // 2

    def warps(self, height, width):
        """The warps of the kept scales, in the authors' order (of the inner size)."""
        return warps(*self.inner_size(height, width))[self.first_scale * len(ROTATIONS_DEG) :]

    def describe(self):
        parts = [f"keypoint step {self.keypoint_step}"]
        if self.crop is not None:
            parts.append(f"centre crop {self.crop}")
        if self.first_scale:
            parts.append(f"scales from {SCALES[self.first_scale]:g}")
        return ", ".join(parts)


@dataclass
class Warp:
    """One of the 25 affine warps: scale index, rotation index, 2x3 matrix, output width and height."""

    scale_index: int
    rotation_index: int
    matrix: np.ndarray  # float32 [2, 3], maps source pixel coordinates to warped ones
    width: int
    height: int


def rotation_matrix(angle_rad):
    """2x2 rotation matrix in float32, as the authors build it."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.asarray([[c, -s], [s, c]], np.float32)


def warps(height, width):
    """The 25 warps in the authors' order (scale-major, rotation-minor)."""
    corners = np.asarray([[0, 0], [0, height], [width, height], [width, 0]], np.float32)
    center = np.mean(corners, 0)
    out = []
    for si, scale in enumerate(SCALES):
        for ri, deg in enumerate(ROTATIONS_DEG):
            m = scale * rotation_matrix(deg / 180 * np.pi)
            moved = (corners - center[None, :]) @ m.transpose()
            low = np.min(moved, 0)
            tw, th = np.round(np.max(moved - low[None, :], 0)).astype(np.int32)
            offset = -m @ center - low
            a = np.concatenate([m, offset[:, None]], 1).astype(np.float32)
            out.append(Warp(si, ri, a, int(tw), int(th)))
    return out


def keypoints(height, width, step=KEYPOINT_STEP):
    """Dense keypoints every `step` pixels (the authors': KEYPOINT_STEP), (x, y) integer [n, 2], x fastest."""
    xs, ys = np.meshgrid(
        np.arange(step, height - step, step),
        np.arange(step, width - step, step),
    )
    return np.hstack((xs.reshape(-1, 1), ys.reshape(-1, 1)))


def warp_points(points, warp):
    """Keypoints moved into a warped image (computed in float64 like the authors' numpy), float32 [n, 2]."""
    moved = points @ warp.matrix[:, :2].transpose() + warp.matrix[:, 2][None, :]
    return moved.astype(np.float32)


def bilinear_table(xs, ys, width, height):
    """Indices and weights of bilinear interpolation at float coordinates (pixel centres at integers).

    Returns (index int64 [4, n], weight float64 [4, n]); neighbours outside the image get index 0 and
    weight 0, so a gather-multiply-sum over the first axis yields the interpolation with a zero border.
    """
    x0 = np.floor(xs)
    y0 = np.floor(ys)
    fx = xs - x0
    fy = ys - y0
    index = np.zeros((4, xs.size), np.int64)
    weight = np.zeros((4, xs.size), np.float64)
    corners = [(0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)]
    for k, (dx, dy, w) in enumerate(corners):
        cx = x0 + dx
        cy = y0 + dy
        inside = (cx >= 0) & (cx < width) & (cy >= 0) & (cy < height)
        index[k] = np.where(inside, cy * width + cx, 0).astype(np.int64)
        weight[k] = np.where(inside, w, 0.0)
    return index, weight


def warp_table(warp, src_height, src_width):
    """Bilinear table of one warp: for every output pixel (row-major), its source neighbours.

    The source coordinate of output pixel (u, v) is the inverse affine map at exact float
    coordinates, as OpenCV 5's warpAffine computes it for float images.
    """
    a = warp.matrix.astype(np.float64)
    inv = np.linalg.inv(np.vstack([a, [0.0, 0.0, 1.0]]))[:2]
    v, u = np.meshgrid(np.arange(warp.height, dtype=np.float64), np.arange(warp.width, dtype=np.float64), indexing="ij")
    sx = inv[0, 0] * u + inv[0, 1] * v + inv[0, 2]
    sy = inv[1, 0] * u + inv[1, 1] * v + inv[1, 2]
    return bilinear_table(sx.reshape(-1), sy.reshape(-1), src_width, src_height)


def feature_size(height, width):
    """Feature map size after the extractor's single 2x2 average pooling."""
    return height // 2, width // 2


def feature_sample_coordinates(points, warp, feat_h, feat_w):
    """Where grid_sample(align_corners=False) reads the features for keypoints of a warped image.

    Follows the authors' interpolate_feats: pool_num = image width // feature width, points moved to
    the pooled grid, normalised with (size - 1) / 2 and then read back by grid_sample's own
    align_corners=False convention.
    """
    pool = warp.width // feat_w
    p = (points.astype(np.float64) + 0.5) / pool - 0.5
    gx = (p[:, 0] - (feat_w - 1) / 2) / ((feat_w - 1) / 2)
    gy = (p[:, 1] - (feat_h - 1) / 2) / ((feat_h - 1) / 2)
    ix = ((gx + 1) * feat_w - 1) / 2
    iy = ((gy + 1) * feat_h - 1) / 2
    return ix, iy


def gaussian_kernel_1d(size=5, sigma=1.5):
    """OpenCV's getGaussianKernel for a given sigma, float32."""
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    k = np.exp(-(x**2) / (2 * sigma**2))
    return (k / k.sum()).astype(np.float32)


def channel_affine():
    """Per-channel (gain, offset) of the authors' input transform on 0..255 gray values."""
    gain = (1.0 / IMAGENET_STD).astype(np.float64)
    offset = (-255.0 * IMAGENET_MEAN / IMAGENET_STD).astype(np.float64)
    return gain, offset
