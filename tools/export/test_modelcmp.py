"""modelcmp.py on the committed plain model: a changed weight and a changed graph are told apart, in a
short message, fast."""

import time
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

import modelcmp

MODEL = Path(__file__).resolve().parents[2] / "models" / "bevplace-ref.onnx"


def changed(model, edit):
    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    edit(copy)
    return copy.SerializeToString()


def centroids(model):
    return next(t for t in model.graph.initializer if t.name.startswith("centroids"))


def bump_centroids(model):
    t = centroids(model)
    a = numpy_helper.to_array(t).copy()
    a[3, 5] += 0.25
    t.CopyFrom(numpy_helper.from_array(a, t.name))


def test_identical_models_give_no_message():
    data = MODEL.read_bytes()
    assert modelcmp.mismatch(data, bytes(data)) is None


def test_changed_weight_names_the_initializer_and_keeps_the_structure():
    model = onnx.load(MODEL)
    name = centroids(model).name
    data = changed(model, bump_centroids)
    start = time.perf_counter()
    message = modelcmp.mismatch(data, MODEL.read_bytes())
    seconds = time.perf_counter() - start
    print(f"{seconds:.2f} s: {message}")
    assert f"{name} (max abs diff 0.25)" in message
    assert "1 of " in message and "structure: the same" in message
    assert modelcmp.first_difference(data, MODEL.read_bytes()) is not None
    assert len(message) < 600
    assert seconds < 30


def test_changed_attribute_is_a_structure_difference():
    model = onnx.load(MODEL)

    def edit(m):
        node = next(n for n in m.graph.node if n.op_type == "AveragePool")
        next(a for a in node.attribute if a.name == "strides").ints[:] = [1, 1]

    other = onnx.load_from_string(changed(model, edit))
    problem = modelcmp.structure_difference(other, model)
    assert problem is not None and "AveragePool" in problem
    assert modelcmp.initializer_differences(other, model) == []


def test_first_difference():
    assert modelcmp.first_difference(b"abcd", b"abcd") is None
    assert modelcmp.first_difference(b"abcd", b"abxd") == 2
    assert modelcmp.first_difference(b"abc", b"abcd") == 3
    big = np.zeros(20_000_000, np.uint8)
    other = big.copy()
    other[12_345_678] = 1
    assert modelcmp.first_difference(big.tobytes(), other.tobytes()) == 12_345_678
