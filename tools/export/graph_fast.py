"""Fast layout of the export graph: graph.py's maths, arranged for tract (`layouts.build(..., layout="fast")`).

The blur, the 25 warps, the light CNN's convolutions and NetVLAD are graph.py's own nodes. What differs:

- the bilinear group CNN on the n keypoints' 5x5 (scale s x rotation t) maps. The plain graph runs
  its 3x3 convolutions as `Conv` on a batch of n tiny images, which tract executes as a per-image
  Im2col and small matrix products: most of the plain graph's time. Here the group features are
  channels-last rows [n, 5 (s), 5 (t), C], and a 3x3 convolution with padding 1 is, for each output
  map row s and each group of output columns, one matrix product of the input block it reads (the 2
  or 3 map rows around s, the columns around the group: `Slice`s) with a constant weight built from
  the kernel (`row_toeplitz`: the 1-D convolution along t, zeros where a tap falls outside the map).
  Bias and ReLU fuse into tract's product; the results are concatenated. columns="rows" makes one
  product per map row (more multiply-adds on zero taps, fewer ops), "tiles3" (default) splits each
  row's outputs into columns {0, 1}, {2}, {3, 4}, "tiles2" into {0, 1, 2}, {3, 4}. The 1x1 shortcut
  convolutions are plain MatMuls of [25 n, C]; the bilinear product reads [n, 25, 8] and [n, 25, 16];
- the keypoint sampling reads channels-last features [pixels, 32] (per bilinear neighbour a row
  gather times its weights, summed), which gives the group CNN's rows directly;
- NetVLAD's Softmax is written as Exp(x - max) / sum (tract's Softmax node takes ~8 ms on [n, 64]);
- norm="reduce" (default) writes the light CNN's InstanceNormalization as ReduceMean, Sub,
  mean of squares, Sqrt, Reciprocal, Mul. tract turns InstanceNormalization into its GroupNorm,
  which sums each channel's values one by one in f32: slower, and about 8x further from the
  PyTorch reference than these reductions (tract, paper checkpoint, max abs diff on the descriptor
  ~9e-6 vs ~1e-6, where onnxruntime's is ~1e-6). norm="op" keeps the plain graph's node.

Every product sums the terms of the plain graph's convolutions (the added zero taps are exact zeros)
in another order, so the descriptors differ from the plain graph's by float rounding only.
"""

import numpy as np

import geometry
import graph

COLUMN_GROUPS = {
    "rows": [[0, 1, 2, 3, 4]],
    "tiles2": [[0, 1, 2], [3, 4]],
    "tiles3": [[0, 1], [2], [3, 4]],
}


def row_toeplitz(w):
    """[Cout, Cin, 3, 3] -> [3 (kh), 5 (t), Cin, 5 (t'), Cout]: for each kernel row kh, the 1-D
    convolution (padding 1) along a map row of channels-last values (t, c) -> (t', o)."""
    cout, cin = w.shape[:2]
    t = np.zeros((3, 5, cin, 5, cout), np.float64)
    for kh in range(3):
        for out_t in range(5):
            for kw in range(3):
                src = out_t + kw - 1
                if 0 <= src < 5:
                    t[kh, src, :, out_t, :] = w[:, :, kh, kw].T
    return t


class _GroupCNN:
    """The group CNN on channels-last rows [S 5 n, C] (row = keypoint * 5 S + s * 5 + t; S = 5 map rows
    unless a variant drops scales)."""

    def __init__(self, g, params, n, columns, scales=5):
        self.g, self.p, self.n, self.s = g, params, n, scales
        self.column_groups = COLUMN_GROUPS[columns]

    def conv3(self, x, name, cin, relu=False):
        """3x3 convolution, padding 1: [5 S n, Cin] -> [5 S n, Cout]."""
        g, n, rows = self.g, self.n, self.s
        w, b = self.p[f"{name}.weight"], self.p[f"{name}.bias"]
        cout = w.shape[0]
        full = row_toeplitz(w)
        x4 = g.op("Reshape", [x, g.ints([n, rows, 5, cin])])
        # The input columns of every column group once, then the map rows of each output row from them
        # (one single-axis Slice each: tract copies a two-axis Slice twice).
        col_parts = []
        for cols in self.column_groups:
            tlo, thi = max(cols[0] - 1, 0), min(cols[-1] + 2, 5)
            if (tlo, thi) != (0, 5):
                col_parts.append(g.op("Slice", [x4, g.ints([tlo]), g.ints([thi]), g.ints([2])], "cols"))
            else:
                col_parts.append(x4)
        outs = []
        for s in range(rows):
            lo, hi = max(s - 1, 0), min(s + 2, rows)
            for cols, col_part in zip(self.column_groups, col_parts):
                tlo, thi = max(cols[0] - 1, 0), min(cols[-1] + 2, 5)
                part = g.op("Slice", [col_part, g.ints([lo]), g.ints([hi]), g.ints([1])], "rows")
                part = g.op("Reshape", [part, g.ints([n, (hi - lo) * (thi - tlo) * cin])])
                mat = full[lo - s + 1 : hi - s + 1, tlo:thi][:, :, :, cols].reshape(-1, len(cols) * cout)
                y = g.op("MatMul", [part, g.const(mat.astype(np.float32), "wrow")], "mm")
                y = g.op("Add", [y, g.const(np.tile(b, len(cols)).astype(np.float32), "b")], "bias")
                outs.append(g.op("Relu", [y]) if relu else y)
        return g.op("Reshape", [g.op("Concat", outs, "rows_out", axis=1), g.ints([n * rows * 5, cout])])

    def conv1(self, x, name):
        """1x1 convolution: [5 S n, Cin] -> [5 S n, Cout]."""
        g = self.g
        w = self.p[f"{name}.weight"][:, :, 0, 0]
        y = g.op("MatMul", [x, g.const(w.T.astype(np.float32), "wmat")], "mm")
        return g.op("Add", [y, g.const(self.p[f"{name}.bias"].astype(np.float32), "b")], "bias")

    def block(self, x, name, cin):
        return self.conv3(self.conv3(x, f"{name}.0", cin, relu=True), f"{name}.2", 64)

    def branch(self, x, net):
        g, cin = self.g, 32
        for stage in ("embed1", "embed2"):
            y = self.block(x, f"{net}_{stage}", cin)
            x = g.op("Relu", [g.op("Add", [y, self.conv1(x, f"{net}_{stage}_short")])])
            cin = 64
        return self.block(x, f"{net}_embed3", 64)


def _instance_norm_reduce(g, x):
    """InstanceNormalization (scale 1, bias 0, eps 1e-5) written as ReduceMean and element-wise ops."""
    mean = g.op("ReduceMean", [x], "mean", axes=[2, 3], keepdims=1)
    d = g.op("Sub", [x, mean], "centred")
    var = g.op("ReduceMean", [g.op("Mul", [d, d], "sq")], "var", axes=[2, 3], keepdims=1)
    inv = g.op("Reciprocal", [g.op("Sqrt", [g.op("Add", [var, g.const(np.array(1e-5, np.float32), "eps")])])])
    return g.op("Mul", [d, inv], "inorm")


def extractor_reduce_norm(g, x, p):
    """The light CNN (graph.py's extractor) with the instance norms as reductions."""
    conv = graph.conv
    x = g.op("Relu", [_instance_norm_reduce(g, conv(g, x, p["w0"], pad=2))])
    x = g.op("Relu", [_instance_norm_reduce(g, conv(g, x, p["w1"], pad=2))])
    x = g.op("AveragePool", [x], "pool", kernel_shape=[2, 2], strides=[2, 2])
    x = g.op("Relu", [_instance_norm_reduce(g, conv(g, x, p["w2"], pad=2))])
    x = _instance_norm_reduce(g, conv(g, x, p["w3"], pad=2))
    return graph.l2_normalize(g, x, axis=1, eps=1e-6)


def keypoint_major(s_index, s_weight, n):
    """graph.sample_tables' warp-major columns reordered keypoint-major: column = keypoint * warps + warp
    (warp = s * 5 + t, its map cell)."""
    cells = s_index.shape[1] // n
    order = (np.arange(cells)[None, :] * n + np.arange(n)[:, None]).reshape(-1)
    return s_index[:, order], s_weight[:, order]


def sample_rows(g, all_feats, s_index, s_weight):
    """Keypoint sampling from channels-last features [pixels, 32] -> group rows [columns, 32]: per
    bilinear neighbour one row Gather and its weight, summed by Adds (tract fuses them; a ReduceSum
    over the neighbour axis is slower)."""
    rows = None
    for k in range(4):
        part = g.op("Gather", [all_feats, g.const(s_index[k].astype(np.int32), "sample_index")], axis=0)
        part = g.op("Mul", [part, g.const(s_weight[k][:, None].astype(np.float32), "sample_weight")])
        rows = part if rows is None else g.op("Add", [rows, part], "group_rows")
    return rows


def local_features(g, rows, params, n, columns="tiles3", scales=5):
    """Bilinear group CNN on the rows [5 S n, 32] of n keypoints -> L2-normalised local features [n, 128]."""
    cnn = _GroupCNN(g, params, n, columns, scales)
    cells = 5 * scales
    x1 = g.op("Reshape", [cnn.branch(rows, "network1"), g.ints([n, cells, 8])])
    x2 = g.op("Reshape", [cnn.branch(rows, "network2"), g.ints([n, cells, 16])])
    x1 = g.op("Transpose", [x1], perm=[0, 2, 1])
    local = g.op("Reshape", [g.op("MatMul", [x1, x2]), g.ints([n, 128])])
    return graph.l2_normalize(g, local, axis=1, eps=1e-6)


def softmax_rows(g, logits):
    """Softmax over axis 1 as Exp(x - max) / sum (tract's Softmax node is slow on [n, 64])."""
    top = g.op("ReduceMax", [logits], "max", axes=[1], keepdims=1)
    e = g.op("Exp", [g.op("Sub", [logits, top], "shifted")])
    return g.op("Div", [e, g.op("ReduceSum", [e, g.ints([1])], "total", keepdims=1)], "assign")


def build(params, height=151, width=151, doc="", columns="tiles3", norm="reduce", variant=None):
    """The fast-layout ONNX model for images of height x width (same input and output as graph.build);
    a geometry.Variant computes less (the default: the paper's graph)."""
    variant = variant or geometry.Variant()
    variant.validate(height, width)
    g = graph.GraphBuilder()
    source, inner = "bev", variant.inner_size(height, width)
    if variant.crop is not None:
        top, left = variant.crop_offset(height, width)
        starts, ends = g.ints([top, left]), g.ints([top + inner[0], left + inner[1]])
        source = g.op("Slice", ["bev", starts, ends, g.ints([2, 3])], "crop")
    warps = variant.warps(height, width)
    groups = graph.size_groups(warps)
    pts = geometry.keypoints(*inner, variant.keypoint_step)
    n = pts.shape[0]

    warped, spans = graph.blur_and_warp(g, *inner, warps, groups, source)
    extractor = {"op": None, "reduce": extractor_reduce_norm}[norm]
    all_feats, feat_offsets = graph.features(g, warped, spans, params, warps, groups, extractor, channels_last=True)

    s_index, s_weight = keypoint_major(*graph.sample_tables(warps, feat_offsets, pts), n)
    rows = sample_rows(g, all_feats, s_index, s_weight)
    local = local_features(g, rows, params, n, columns, len(warps) // 5)
    graph.netvlad_and_output(g, local, params, softmax=softmax_rows)
    return graph.finish(g, height, width, doc)
