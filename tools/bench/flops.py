"""Multiply-adds per image of an exported ONNX graph, by operator type and by part of the pipeline.

    python3 tools/bench/flops.py MODEL.onnx [MODEL2.onnx ...] [--time-ms T ...]

Counts Conv (kernel taps times output values, zero padding included) and MatMul (dense, zeros of
constant weights included; how much of it falls on zeros of constant MatMul weights is printed too)
from the shapes onnx.shape_inference gives. Element-wise ops, reductions, pooling, slices,
concatenations and gathers are counted as 'other' (the values they write; reshapes are free). With
--time-ms (one per model) it also prints the achieved GMAC/s and GFLOP/s (2 FLOPs per multiply-add).
"""

import argparse
from collections import defaultdict

import numpy as np
import onnx
from onnx import numpy_helper, shape_inference


def shapes_of(model):
    inferred = shape_inference.infer_shapes(model, strict_mode=True)
    shapes = {}
    for vi in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output):
        dims = [d.dim_value for d in vi.type.tensor_type.shape.dim]
        shapes[vi.name] = dims
    for init in model.graph.initializer:
        shapes[init.name] = list(init.dims)
    return shapes


def count(model):
    """({op type: multiply-adds}, {part: multiply-adds}, values written by other ops, multiply-adds
    that are not on zeros of constant MatMul weights)."""
    shapes = shapes_of(model)
    consts = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer if len(i.dims) == 2}
    by_op, by_part = defaultdict(int), defaultdict(int)
    part = "blur+warp+extractor"
    other = nonzero_macs = 0
    for node in model.graph.node:
        out = shapes.get(node.output[0])
        if node.op_type == "Gather" and node.input[1].startswith("sample_index"):
            part = "group CNN + NetVLAD"  # from the keypoint sampling on (both layouts)
        if node.op_type == "Conv":
            macs = int(np.prod(out)) * int(np.prod(shapes[node.input[1]][1:]))
            nonzero_macs += macs
        elif node.op_type == "MatMul":
            macs = int(np.prod(out)) * shapes[node.input[0]][-1]
            w = consts.get(node.input[1])
            nonzero_macs += macs if w is None else int(np.prod(out)) // w.shape[-1] * int(np.count_nonzero(w))
        else:
            macs = 0
            if out is not None and node.op_type not in ("Reshape", "Flatten", "Squeeze", "Unsqueeze"):
                other += int(np.prod(out))
        if macs:
            by_op[node.op_type] += macs
            by_part[part] += macs
    return dict(by_op), dict(by_part), other, nonzero_macs


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+")
    ap.add_argument("--time-ms", type=float, nargs="*", default=[], help="measured ms per image, one per model")
    args = ap.parse_args()
    for i, path in enumerate(args.models):
        by_op, by_part, other, nonzero = count(onnx.load(path))
        total = sum(by_op.values())
        print(f"{path}: {total / 1e9:.3f} GMAC per image ({2 * total / 1e9:.2f} GFLOP)")
        for k, v in sorted(by_part.items()):
            print(f"  {k:24s} {v / 1e9:7.3f} GMAC")
        for k, v in sorted(by_op.items()):
            print(f"  {k:24s} {v / 1e9:7.3f} GMAC")
        print(f"  of which MatMul on constant zeros: {(total - nonzero) / 1e9:.3f} GMAC")
        print(f"  other ops write {other / 1e6:.1f} M values")
        if i < len(args.time_ms):
            t = args.time_ms[i] / 1e3
            print(f"  at {args.time_ms[i]:.1f} ms: {total / t / 1e9:.1f} GMAC/s, {2 * total / t / 1e9:.1f} GFLOP/s")


if __name__ == "__main__":
    main()
