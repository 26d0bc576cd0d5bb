"""Export path: the whole BEVPlace pipeline as one ONNX graph of standard operators.

Input `bev` float32 [1, 1, H, W] holds the BEV image as its 8-bit PNG stores it (0..255); output
`descriptor` float32 [1, 8192] is L2-normalised. The fixed geometry (blur kernel, the 25 warps, the
keypoint sampling) becomes constant index and weight tensors, and two linear steps are folded:

- the per-channel input transform and the (x - 127) / 128 normalisation are affine, and the blur and
  the bilinear warp commute with them (their weights sum to one), so the graph blurs and warps the gray
  image once and the first convolution sees two channels: the warped gray values and the warp's
  in-image weight (what the constant border of 127 leaves). Its weights are the authors' first-layer
  weights combined accordingly: the same maths, with float rounding the only difference;
- each warp runs the CNN as its own batch-1 call, sharing the weights.

The building blocks (GraphBuilder, blur_and_warp, features, sample_tables, netvlad_and_output,
finish) serve the fast layout too (graph_fast.py, which imports this module); layouts.py picks a
layout by name.
"""

import hashlib

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

import geometry

OPSET = 17


class GraphBuilder:
    """Collects nodes and initializers; names every intermediate value."""

    def __init__(self):
        self.nodes = []
        self.initializers = []
        self.known = {}
        self.counter = 0

    def name(self, hint):
        self.counter += 1
        return f"{hint}_{self.counter}"

    def const(self, array, hint="c"):
        """An initializer; identical arrays share one."""
        array = np.ascontiguousarray(array)
        key = (array.dtype.str, array.shape, hashlib.sha256(array.tobytes()).hexdigest())
        if key not in self.known:
            self.known[key] = self.name(hint)
            self.initializers.append(numpy_helper.from_array(array, self.known[key]))
        return self.known[key]

    def ints(self, values, hint="shape"):
        return self.const(np.asarray(values, np.int64), hint)

    def op(self, op_type, inputs, hint=None, **attrs):
        out = self.name(hint or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=out, **attrs))
        return out


def conv(g, x, weight, bias=None, pad=0):
    """A square Conv node with constant float32 weight (and bias)."""
    inputs = [x, g.const(weight.astype(np.float32), "w")]
    if bias is not None:
        inputs.append(g.const(bias.astype(np.float32), "b"))
    k = weight.shape[-1]
    return g.op("Conv", inputs, "conv", kernel_shape=[k, k], pads=[pad] * 4)


def _instance_norm(g, x, channels):
    scale = g.const(np.ones(channels, np.float32), "in_scale")
    bias = g.const(np.zeros(channels, np.float32), "in_bias")
    return g.op("InstanceNormalization", [x, scale, bias], "inorm", epsilon=1e-5)


def l2_normalize(g, x, axis, eps):
    """x / max(||x||, eps) along axis."""
    norm = g.op("ReduceL2", [x], "norm", axes=[axis], keepdims=1)
    norm = g.op("Max", [norm, g.const(np.array(eps, np.float32), "eps")])
    return g.op("Div", [x, norm], "l2n")


def size_groups(warps):
    """Warps that share one CNN call: each warp alone (tract runs batch-1 convolutions over twice
    as fast per image as batched ones)."""
    return [[i] for i in range(len(warps))]


def _first_conv_weights(w0):
    """Fold the input transform and the border normalisation into the first conv: [16, 2, 5, 5]."""
    gain, offset = geometry.channel_affine()
    w0 = w0.astype(np.float64)
    on_gray = np.einsum("ockl,c->okl", w0, gain / 128.0)
    on_inside = np.einsum("ockl,c->okl", w0, (offset - geometry.BORDER_VALUE) / 128.0)
    return np.stack([on_gray, on_inside], axis=1)


def _extractor(g, x, p):
    """The light CNN on a batch of warped images [B, 2, h, w] -> L2-normalised features [B, 32, h/2, w/2]."""
    x = g.op("Relu", [_instance_norm(g, conv(g, x, p["w0"], pad=2), 16)])
    x = g.op("Relu", [_instance_norm(g, conv(g, x, p["w1"], pad=2), 32)])
    x = g.op("AveragePool", [x], "pool", kernel_shape=[2, 2], strides=[2, 2])
    x = g.op("Relu", [_instance_norm(g, conv(g, x, p["w2"], pad=2), 32)])
    x = _instance_norm(g, conv(g, x, p["w3"], pad=2), 32)
    return l2_normalize(g, x, axis=1, eps=1e-6)


def _group_branch(g, x, p, net):
    def block(x, name):
        y = conv(g, x, p[f"{name}.0.weight"], p[f"{name}.0.bias"], pad=1)
        return conv(g, g.op("Relu", [y]), p[f"{name}.2.weight"], p[f"{name}.2.bias"], pad=1)

    for stage in ("embed1", "embed2"):
        short = conv(g, x, p[f"{net}_{stage}_short.weight"], p[f"{net}_{stage}_short.bias"])
        x = g.op("Relu", [g.op("Add", [block(x, f"{net}_{stage}"), short])])
    return block(x, f"{net}_embed3")


def params_from_net(net):
    """numpy copies of the weights the graph needs, from a bevnet.BEVPlaceNet."""
    cnn = net.cnn
    p = {
        "w0": cnn.conv0[0].weight.detach().numpy(),
        "w1": cnn.conv0[3].weight.detach().numpy(),
        "w2": cnn.conv1[0].weight.detach().numpy(),
        "w3": cnn.conv1[3].weight.detach().numpy(),
        "vlad_w": net.netvlad.conv.weight.detach().numpy()[:, :, 0, 0],
        "centroids": net.netvlad.centroids.detach().numpy(),
    }
    for k, v in net.group_cnn.state_dict().items():
        p[k] = v.numpy()
    return p


def blur_and_warp(g, height, width, warps, groups, source="bev"):
    """Cumulative blur of the image `source` [1, 1, height, width] and the warps as one gather:
    ([2, all warped pixels], spans per group)."""
    # Cumulative blur of the gray image: blurred[s] is blurred s times.
    k = geometry.gaussian_kernel_1d()
    kernel = np.outer(k, k).astype(np.float32)[None, None]
    blurred = [source]
    for _ in range(4):
        padded = g.op("Pad", [blurred[-1], g.ints([0, 0, 2, 2, 0, 0, 2, 2], "pads")], "pad", mode="reflect")
        blurred.append(g.op("Conv", [padded, g.const(kernel, "gauss")], "blur", kernel_shape=[5, 5]))
    flat = g.op(
        "Concat", [g.op("Reshape", [b, g.ints([height * width])]) for b in blurred], "blurred_flat", axis=0
    )

    # All 25 warps as one gather: [4 neighbours, all warped pixels of all groups].
    index, weight, spans = [], [], []
    for members in groups:
        start = sum(i.shape[1] for i in index)
        for wi in members:
            idx, wt = geometry.warp_table(warps[wi], height, width)
            index.append(idx + warps[wi].scale_index * height * width)
            weight.append(wt)
        spans.append((start, sum(i.shape[1] for i in index)))
    weight_c = g.const(np.concatenate(weight, 1).astype(np.float32), "warp_weight")
    gathered = g.op("Gather", [flat, g.const(np.concatenate(index, 1).astype(np.int32), "warp_index")], axis=0)
    gray = g.op("ReduceSum", [g.op("Mul", [gathered, weight_c]), g.ints([0])], keepdims=1)
    inside = g.op("ReduceSum", [weight_c, g.ints([0])], "inside", keepdims=1)
    warped = g.op("Concat", [gray, inside], "warped", axis=0)  # [2, all pixels]
    return warped, spans


def features(g, warped, spans, params, warps, groups, extractor=None, channels_last=False):
    """The light CNN on every warp group: ([32, all feature pixels], {warp: (offset, fh, fw)});
    channels_last gives [all feature pixels, 32] instead."""
    extractor = extractor or _extractor
    w0 = _first_conv_weights(params["w0"])
    cnn = dict(params, w0=w0)
    parts, feat_offsets, offset = [], {}, 0
    for members, (start, end) in zip(groups, spans):
        h, w = warps[members[0]].height, warps[members[0]].width
        part = g.op("Slice", [warped, g.ints([start]), g.ints([end]), g.ints([1])])
        part = g.op("Reshape", [part, g.ints([2, len(members), h, w])])
        part = g.op("Transpose", [part], perm=[1, 0, 2, 3])
        feat = extractor(g, part, cnn)
        fh, fw = geometry.feature_size(h, w)
        feat = g.op("Reshape", [feat, g.ints([len(members), 32, fh * fw])])
        if channels_last:
            feat = g.op("Transpose", [feat], perm=[0, 2, 1])
            parts.append(g.op("Reshape", [feat, g.ints([len(members) * fh * fw, 32])]))
        else:
            feat = g.op("Transpose", [feat], perm=[1, 0, 2])
            parts.append(g.op("Reshape", [feat, g.ints([32, len(members) * fh * fw])]))
        for b, wi in enumerate(members):
            feat_offsets[wi] = (offset + b * fh * fw, fh, fw)
        offset += len(members) * fh * fw
    return g.op("Concat", parts, "features", axis=0 if channels_last else 1), feat_offsets


def sample_tables(warps, feat_offsets, pts):
    """Keypoint sampling tables, warp-major: column = warp * n + keypoint (index int64, weight float64 [4, 25 n])."""
    s_index, s_weight = [], []
    for wi, warp in enumerate(warps):
        base, fh, fw = feat_offsets[wi]
        ix, iy = geometry.feature_sample_coordinates(geometry.warp_points(pts, warp), warp, fh, fw)
        idx, wt = geometry.bilinear_table(ix, iy, fw, fh)
        s_index.append(idx + base)
        s_weight.append(wt)
    return np.concatenate(s_index, 1), np.concatenate(s_weight, 1)


def netvlad_and_output(g, local, params, softmax=None):
    """NetVLAD on local features [n, 128] and the final L2 norm into the `descriptor` output
    (softmax(g, logits) replaces the Softmax node when given)."""
    logits = g.op("MatMul", [local, g.const(params["vlad_w"].T.astype(np.float32), "vlad_w")])
    assign = softmax(g, logits) if softmax else g.op("Softmax", [logits], axis=1)
    vlad = g.op("MatMul", [g.op("Transpose", [assign], perm=[1, 0]), local])
    mass = g.op("Transpose", [g.op("ReduceSum", [assign, g.ints([0])], keepdims=1)], perm=[1, 0])
    vlad = g.op("Sub", [vlad, g.op("Mul", [mass, g.const(params["centroids"].astype(np.float32), "centroids")])])
    vlad = l2_normalize(g, vlad, axis=1, eps=1e-12)
    vlad = g.op("Reshape", [vlad, g.ints([1, 64 * 128])])
    norm = g.op("ReduceL2", [vlad], "norm", axes=[1], keepdims=1)
    norm = g.op("Max", [norm, g.const(np.array(1e-12, np.float32), "eps")])
    g.nodes.append(helper.make_node("Div", [vlad, norm], ["descriptor"], name="descriptor"))


def finish(g, height, width, doc):
    """The checked model of g's nodes: input `bev` [1, 1, height, width], output `descriptor`."""
    graph = helper.make_graph(
        g.nodes,
        "bevplace",
        [helper.make_tensor_value_info("bev", TensorProto.FLOAT, [1, 1, height, width])],
        [helper.make_tensor_value_info("descriptor", TensorProto.FLOAT, [1, 64 * 128])],
        g.initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="bevplace-edge")
    model.doc_string = doc
    onnx.checker.check_model(model)
    return model


def build(params, height=151, width=151, doc=""):
    """The ONNX model of the plain layout (the graph described above) for images of height x width."""
    g = GraphBuilder()
    warps = geometry.warps(height, width)
    groups = size_groups(warps)
    pts = geometry.keypoints(height, width)
    n = pts.shape[0]

    warped, spans = blur_and_warp(g, height, width, warps, groups)
    all_feats, feat_offsets = features(g, warped, spans, params, warps, groups)

    # Keypoint sampling of every warp's features, warp-major: column = warp * n + keypoint.
    s_index, s_weight = sample_tables(warps, feat_offsets, pts)
    sampled = g.op("Gather", [all_feats, g.const(s_index.astype(np.int32), "sample_index")], axis=1)
    sampled = g.op("Mul", [sampled, g.const(s_weight.astype(np.float32), "sample_weight")])
    sampled = g.op("ReduceSum", [sampled, g.ints([1])], keepdims=0)  # [32, 25 n]
    sampled = g.op("Reshape", [sampled, g.ints([32, 25, n])])
    group = g.op("Transpose", [sampled], perm=[2, 0, 1])
    group = g.op("Reshape", [group, g.ints([n, 32, 5, 5])], "group_features")

    # Bilinear group CNN -> local features [n, 128].
    x1 = g.op("Reshape", [_group_branch(g, group, params, "network1"), g.ints([n, 8, 25])])
    x2 = g.op("Reshape", [_group_branch(g, group, params, "network2"), g.ints([n, 16, 25])])
    x2 = g.op("Transpose", [x2], perm=[0, 2, 1])
    local = g.op("Reshape", [g.op("MatMul", [x1, x2]), g.ints([n, 128])])
    local = l2_normalize(g, local, axis=1, eps=1e-6)

    netvlad_and_output(g, local, params)
    return finish(g, height, width, doc)
