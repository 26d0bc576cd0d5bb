"""Split layout: the fast graph's computation (graph_fast.py) as several ONNX graphs that run side by
side on `lanes` threads, each single-threaded in tract (`export.py --split LANES`).

tract splits only matrix products over threads; the warps and the keypoints are independent, so a
lane takes a share of each instead. Per scan and lane j:

1. `extract<j>.onnx`: `bev` [1, 1, H, W] -> `features` [P_j, 32]: the blur, then the warps of lane j
   (a share of the 25 balanced by pixel count) through the light CNN, channels-last;
2. `sample<j>.onnx`: `features0` .. `features<L-1>` (every lane's step 1) -> `rows` [25 m, 32]: the
   keypoint sampling of lane j's m keypoints (keypoints j m .. (j + 1) m; the last lane's missing
   ones are padding with zero weights);
3. `group.onnx` (one file, one plan, a run state per lane): `rows` -> `local` [m, 128], the bilinear
   group CNN and its L2 norm;
4. `head.onnx` (lane 0, after the others): `local0` .. `local<L-1>` -> `descriptor` [1, 8192]: the
   n real keypoints' rows (padding dropped), NetVLAD and the final norm.

Every node is graph_fast's own, on a share of its rows, so the descriptor equals the fast graph's up
to float rounding. `split.json` names the parts with their sha256; the model's sha256 is the
manifest's (so it covers every part).
"""

import hashlib
import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper

import geometry
import graph
import graph_fast

FORMAT = "bevplace-split"
VERSION = 1
MANIFEST = "split.json"


def lane_warps(warps, lanes):
    """The warps of each lane: largest first, each to the lane with the fewest pixels so far."""
    load = [0] * lanes
    members = [[] for _ in range(lanes)]
    for wi in sorted(range(len(warps)), key=lambda i: (-warps[i].height * warps[i].width, i)):
        lane = min(range(lanes), key=lambda j: (load[j], j))
        members[lane].append(wi)
        load[lane] += warps[wi].height * warps[wi].width
    return [sorted(m) for m in members]


def _finish(g, inputs, outputs, doc):
    """A checked model of g's nodes with the given (name, shape) float32 inputs and outputs."""
    value = lambda name, shape: helper.make_tensor_value_info(name, TensorProto.FLOAT, list(shape))  # noqa: E731
    model = helper.make_model(
        helper.make_graph(g.nodes, "bevplace", [value(*i) for i in inputs], [value(*o) for o in outputs], g.initializers),
        opset_imports=[helper.make_opsetid("", graph.OPSET)],
        producer_name="bevplace-edge",
    )
    model.doc_string = doc
    onnx.checker.check_model(model)
    return model


def _output(g, value, name):
    g.nodes.append(helper.make_node("Identity", [value], [name], name=name))


def build(params, height=151, width=151, doc="", lanes=2, columns="tiles3"):
    """The split model: {"extract": [...], "sample": [...], "group": m, "head": m, "keypoints_per_lane": m}."""
    if not 1 <= lanes <= 8:
        raise ValueError(f"lanes must be 1 to 8, got {lanes}")
    warps = geometry.warps(height, width)
    pts = geometry.keypoints(height, width)
    n = pts.shape[0]
    per_lane = -(-n // lanes)

    extract, offsets, pixels, base = [], {}, [], 0
    for j, members in enumerate(lane_warps(warps, lanes)):
        g = graph.GraphBuilder()
        groups = [[wi] for wi in members]
        warped, spans = graph.blur_and_warp(g, height, width, warps, groups)
        feats, local_offsets = graph.features(
            g, warped, spans, params, warps, groups, graph_fast.extractor_reduce_norm, channels_last=True
        )
        count = int(sum(np.prod(geometry.feature_size(warps[wi].height, warps[wi].width)) for wi in members))
        _output(g, feats, "features")
        extract.append(_finish(g, [("bev", [1, 1, height, width])], [("features", [count, 32])], f"{doc}; extract {j}"))
        offsets.update({wi: (base + o, fh, fw) for wi, (o, fh, fw) in local_offsets.items()})
        pixels.append(count)
        base += count

    s_index, s_weight = graph_fast.keypoint_major(*graph.sample_tables(warps, offsets, pts), n)
    pad = per_lane * lanes - n
    s_index = np.concatenate([s_index, np.zeros((4, 25 * pad), s_index.dtype)], 1)
    s_weight = np.concatenate([s_weight, np.zeros((4, 25 * pad), s_weight.dtype)], 1)
    feature_inputs = [(f"features{i}", [count, 32]) for i, count in enumerate(pixels)]
    sample = []
    for j in range(lanes):
        g = graph.GraphBuilder()
        all_feats = g.op("Concat", [name for name, _ in feature_inputs], "features", axis=0)
        cols = slice(25 * per_lane * j, 25 * per_lane * (j + 1))
        _output(g, graph_fast.sample_rows(g, all_feats, s_index[:, cols], s_weight[:, cols]), "rows")
        sample.append(_finish(g, feature_inputs, [("rows", [25 * per_lane, 32])], f"{doc}; sample {j}"))

    g = graph.GraphBuilder()
    _output(g, graph_fast.local_features(g, "rows", params, per_lane, columns), "local")
    group = _finish(g, [("rows", [25 * per_lane, 32])], [("local", [per_lane, 128])], f"{doc}; group")

    g = graph.GraphBuilder()
    local_inputs = [(f"local{j}", [per_lane, 128]) for j in range(lanes)]
    local = g.op("Concat", [name for name, _ in local_inputs], "local", axis=0)
    if pad:
        local = g.op("Slice", [local, g.ints([0]), g.ints([n]), g.ints([0])], "keypoints")
    graph.netvlad_and_output(g, local, params, softmax=graph_fast.softmax_rows)
    head = _finish(g, local_inputs, [("descriptor", [1, 64 * 128])], f"{doc}; head")
    return {"extract": extract, "sample": sample, "group": group, "head": head, "keypoints_per_lane": per_lane}


def save(parts, folder, doc=""):
    """Write the parts and split.json into folder; returns the manifest's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)

    def write(model, name):
        data = model.SerializeToString()
        (folder / name).write_bytes(data)
        return {"file": name, "sha256": hashlib.sha256(data).hexdigest()}

    lanes = len(parts["extract"])
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "doc": doc,
        "lanes": lanes,
        "keypoints_per_lane": parts["keypoints_per_lane"],
        "extract": [write(m, f"extract{j}.onnx") for j, m in enumerate(parts["extract"])],
        "sample": [write(m, f"sample{j}.onnx") for j, m in enumerate(parts["sample"])],
        "group": write(parts["group"], "group.onnx"),
        "head": write(parts["head"], "head.onnx"),
    }
    path = folder / MANIFEST
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path


def run(sessions, gray):
    """The descriptor of gray (H x W) through the split model's onnxruntime sessions (same keys as build)."""
    bev = gray[None, None].astype(np.float32)
    feats = [s.run(None, {"bev": bev})[0] for s in sessions["extract"]]
    inputs = {f"features{i}": f for i, f in enumerate(feats)}
    rows = [s.run(None, inputs)[0] for s in sessions["sample"]]
    local = [sessions["group"].run(None, {"rows": r})[0] for r in rows]
    return sessions["head"].run(None, {f"local{j}": v for j, v in enumerate(local)})[0][0]
