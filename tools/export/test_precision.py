"""precision.py on the seeded model: the f16 and int8 variants run in onnxruntime, keep the float32
input and output, and give descriptors close to the float32 model's on synthetic images."""

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

import precision
import synth

ROOT = Path(__file__).resolve().parents[2]
SEEDED = ROOT / "models" / "bevplace-ref.onnx"


def session(path):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), options)


def cosines(variant, seeds=(1000, 424242)):
    ref, var = session(SEEDED), session(variant)
    out = []
    for seed in seeds:
        x = synth.bev_image(seed).astype(np.float32)[None, None]
        a = ref.run(None, {"bev": x})[0][0].astype(np.float64)
        b = var.run(None, {"bev": x})[0][0].astype(np.float64)
        assert b.shape == (8192,) and np.isfinite(b).all()
        out.append(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    return out


def check_io(path):
    model = onnx.load(path)
    f32 = onnx.TensorProto.FLOAT
    assert [i.name for i in model.graph.input] == ["bev"]
    assert [o.name for o in model.graph.output] == ["descriptor"]
    assert model.graph.input[0].type.tensor_type.elem_type == f32
    assert model.graph.output[0].type.tensor_type.elem_type == f32


def test_f16(tmp_path):
    pytest.importorskip("onnxconverter_common")
    out = precision.convert(SEEDED, tmp_path / "f16.onnx", "f16")
    check_io(out)
    model = onnx.load(out)
    f16 = onnx.TensorProto.FLOAT16
    assert sum(t.data_type == f16 for t in model.graph.initializer) > 10
    cos = cosines(out)
    print("f16 cosines", cos)
    assert min(cos) > 0.99


def test_int8(tmp_path):
    pytest.importorskip("onnxruntime.quantization")
    out = precision.convert(SEEDED, tmp_path / "int8.onnx", "int8", calibration=4)
    check_io(out)
    model = onnx.load(out)
    assert any(n.op_type == "QuantizeLinear" for n in model.graph.node)
    cos = cosines(out)
    print("int8 cosines", cos)
    # The seeded random weights are harder on int8 than the paper checkpoint (0.9986 there).
    assert min(cos) > 0.9


def test_calibration_is_synthetic():
    imgs = precision.calibration_images(3, 151)
    assert len(imgs) == 3 and imgs[0].shape == (1, 1, 151, 151) and imgs[0].dtype == np.float32
    assert np.array_equal(imgs[1][0, 0], synth.bev_image(1).astype(np.float32))
