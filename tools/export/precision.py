"""Reduced-precision variants of an exported BEVPlace graph (same input `bev` and output `descriptor`,
both float32).

    python3 tools/export/precision.py --model IN.onnx --out OUT.onnx --precision f16
    python3 tools/export/precision.py --model IN.onnx --out OUT.onnx --precision int8 [--calibration 32]

f16: weights and activations in float16 (onnxconverter-common), input and output kept float32; the ops
in F16_BLOCK (and the converter's own block list) stay float32 behind Casts.

int8: static quantisation in QDQ format (onnxruntime.quantization): int8 per-channel weights and
uint8 activations around the ops in INT8_OPS, calibrated (MinMax) on our own synthetic BEV images
(synth.bev_image(seed) for seeds 0..N-1). Everything else stays float32.

Never calibrate on ../shared data: the calibration set is synthetic by construction.
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnx

sys.path.insert(0, str(Path(__file__).resolve().parent))

import synth  # noqa: E402

# Float32 islands of the f16 graph (besides the converter's own list, which keeps Max, the norm
# clamps): the normalisations and reductions. With them in f16, tract's descriptor of the paper
# model on aarch64 with FP16 arithmetic (qemu-user -cpu max) had cosine -0.03 to fp32; with them in
# f32, 0.99999 (plain layout; docs/model.md).
F16_BLOCK = ["InstanceNormalization", "ReduceL2", "ReduceMean", "Softmax", "Exp", "Sqrt", "Reciprocal"]
# Ops that get QDQ pairs in the int8 graph. MatMul is left out: quantising the bilinear outer
# product and NetVLAD products drops the paper model's cosine to fp32 to about 0.22.
INT8_OPS = ["Conv"]


def input_size(model):
    dims = model.graph.input[0].type.tensor_type.shape.dim
    return dims[2].dim_value, dims[3].dim_value


def int8_exclude(model):
    """Nodes kept float32 in the int8 graph: the blur (its input is the raw 0..255 image, tiny
    kernel) and each first extractor convolution, whose two input channels (warped gray value and
    in-image weight) have very different ranges and would share one activation scale."""
    inits = {t.name: t for t in model.graph.initializer}
    out = []
    for node in model.graph.node:
        if node.op_type != "Conv":
            continue
        w = inits.get(node.input[1])
        if node.name.startswith("blur") or (w is not None and len(w.dims) == 4 and w.dims[1] <= 2):
            out.append(node.name)
    return out


def calibration_images(n, size):
    """The first n synthetic BEV images as the model's input, float32 [1, 1, size, size] (0..255)."""
    return [synth.bev_image(seed, size).astype(np.float32)[None, None] for seed in range(n)]


def unshare_blocked_initializers(model, block):
    """Give blocked nodes their own copy of every initializer they share with other nodes.

    The converter keeps an initializer float32 when any blocked node reads it, so a shared one
    (the exporter reuses equal constants, e.g. a zero vector as InstanceNormalization's B and as a
    convolution's bias) would leave the other reader with mixed float16 / float32 inputs.
    """
    inits = {t.name: t for t in model.graph.initializer}
    readers = {}
    for node in model.graph.node:
        for name in node.input:
            readers.setdefault(name, []).append(node)
    for node in model.graph.node:
        if node.op_type not in block:
            continue
        for k, name in enumerate(node.input):
            if name in inits and any(r.op_type not in block for r in readers[name]):
                copy = onnx.TensorProto()
                copy.CopyFrom(inits[name])
                copy.name = f"{name}_f32_{node.name}"
                model.graph.initializer.append(copy)
                node.input[k] = copy.name


def to_f16(model, block=None):
    from onnxconverter_common import float16

    block = list(float16.DEFAULT_OP_BLOCK_LIST) + list(F16_BLOCK if block is None else block)
    unshare_blocked_initializers(model, block)
    out = float16.convert_float_to_float16(model, keep_io_types=True, op_block_list=block)
    # The converter casts a blocked output node's result to float16 (keep_io_types or not): refuse.
    f32 = onnx.TensorProto.FLOAT
    last = {o: n for n in out.graph.node for o in n.output}
    for o in out.graph.output:
        cast = last.get(o.name)
        if o.type.tensor_type.elem_type != f32 or (
            cast is not None and cast.op_type == "Cast" and cast.attribute[0].i != f32
        ):
            raise ValueError(f"output {o.name} is not float32 after conversion; unblock its producer")
    return out


def to_int8(model_path, out, n, per_channel=True, ops=None, exclude=None):
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    model = onnx.load(model_path)
    h, w = input_size(model)
    name = model.graph.input[0].name

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.items = iter(calibration_images(n, h) if h == w else [])

        def get_next(self):
            x = next(self.items, None)
            return None if x is None else {name: x}

    if h != w:
        raise SystemExit("synthetic calibration images are square; the model input is not")
    with tempfile.TemporaryDirectory() as tmp:
        # Shape-inferred copy so that the quantiser knows every tensor's type.
        inferred = Path(tmp) / "inferred.onnx"
        onnx.save(onnx.shape_inference.infer_shapes(model), inferred)
        quantize_static(
            str(inferred),
            str(out),
            Reader(),
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=list(INT8_OPS if ops is None else ops),
            nodes_to_exclude=list(int8_exclude(model) if exclude is None else exclude),
            per_channel=per_channel,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            extra_options={"CalibTensorRangeSymmetric": False},
        )
    return onnx.load(out)


def convert(model_path, out, precision, calibration=32, per_channel=True):
    """Write the precision variant of model_path to out; returns the written path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if precision == "f16":
        model = to_f16(onnx.load(model_path))
    elif precision == "int8":
        model = to_int8(model_path, out, calibration, per_channel)
    else:
        raise ValueError(f"unknown precision {precision!r}")
    doc = model.doc_string or ""
    note = f"{precision} variant (tools/export/precision.py" + (
        f", {calibration} synthetic calibration images)" if precision == "int8" else ")"
    )
    model.doc_string = f"{doc}; {note}" if doc else note
    onnx.save(model, out)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="float32 ONNX model (tools/export/export.py)")
    ap.add_argument("--out", required=True, help="ONNX file to write")
    ap.add_argument("--precision", required=True, choices=["f16", "int8"])
    ap.add_argument("--calibration", type=int, default=32, help="synthetic calibration images (int8)")
    ap.add_argument("--per-tensor", action="store_true", help="int8: one weight scale per tensor")
    args = ap.parse_args()
    if args.calibration < 1:
        ap.error("--calibration must be at least 1")
    path = convert(args.model, args.out, args.precision, args.calibration, not args.per_tensor)
    print(f"wrote {path} ({path.stat().st_size} bytes): {args.precision} variant of {args.model}")


if __name__ == "__main__":
    main()
