"""The fast layout (graph_fast.py) against the plain export: same descriptors up to float rounding
(onnxruntime), and both exports unchanged (structure, and byte for byte) from the committed models."""

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

import bevnet
import export
import graph
import layouts
import modelcmp
import reference
import seeded
import synth

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"
CHECKPOINT = SHARED / "checkpoints" / "bevplace_paper_kitti.pth.tar"
KITTI_IMGS = SHARED / "datasets" / "kitti_bev" / "KITTI" / "00" / "imgs"
TOLERANCE = 1e-5
COMMITTED = {"plain": "bevplace-ref.onnx", "fast": "bevplace-ref-fast.onnx"}


def session(model):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return ort.InferenceSession(model.SerializeToString(), options)


def run(sess, gray):
    return sess.run(None, {"bev": gray[None, None].astype(np.float32)})[0][0]


def images(size=151):
    scene = synth.bev_image(424242, size)
    return [
        ("empty", np.zeros((size, size), np.uint8)),
        ("saturated", np.full((size, size), 255, np.uint8)),
        ("scene_a", scene),
        ("scene_a_rot90", np.ascontiguousarray(np.rot90(scene))),
        ("scene_3", synth.bev_image(3, size)),
        ("scene_4", synth.bev_image(4, size)),
    ]


def compare(params, imgs, size=151):
    plain = session(graph.build(params, size, size))
    fast = session(layouts.build(params, size, size, layout="fast"))
    worst, worst_cos = 0.0, 1.0
    for name, img in imgs:
        a, b = run(plain, img).astype(np.float64), run(fast, img).astype(np.float64)
        diff = np.abs(a - b).max()
        cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
        print(f"{name}: max abs diff {diff:.2e}, 1 - cosine {1 - cos:.1e}")
        assert diff <= TOLERANCE, name
        worst, worst_cos = max(worst, diff), min(worst_cos, cos)
    return worst, worst_cos


def test_fast_layout_equals_plain_on_seeded_weights():
    worst, cos = compare(graph.params_from_net(seeded.seeded_net(0)), images())
    print(f"seeded weights: fast vs plain max abs diff {worst:.2e}, 1 - min cosine {1 - cos:.1e}")
    assert cos >= 0.99999


def test_fast_layout_other_image_size():
    compare(graph.params_from_net(seeded.seeded_net(0, 96)), images(96)[:3], 96)


def test_fast_layout_has_no_group_convolutions():
    model = layouts.build(graph.params_from_net(seeded.seeded_net(0)), layout="fast")
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    assert len(convs) == 4 + 25 * 4  # the blur and the light CNN only


def test_unknown_layout_is_refused():
    with pytest.raises(ValueError, match="layout"):
        layouts.build(graph.params_from_net(seeded.seeded_net(0)), layout="quick")


def export_seeded(tmp_path, layout):
    """The seeded reference weights exported as make_reference_model.py does: (written, committed) paths."""
    name = COMMITTED[layout]
    out = export.export(seeded.seeded_net(0, 151), tmp_path / name, 151, "seeded reference weights, seed 0", layout)
    return out, ROOT / "models" / name


@pytest.mark.parametrize("layout", sorted(COMMITTED))
def test_export_is_byte_identical_to_committed_model(tmp_path, layout):
    """The exporter still writes the committed model exactly (maps record its sha256; the demo map the
    fast one's); a mismatch names the first differing byte and the initializers that differ."""
    out, committed = export_seeded(tmp_path, layout)
    problem = modelcmp.mismatch(out.read_bytes(), committed.read_bytes())
    assert problem is None, problem


@pytest.mark.parametrize("layout", sorted(COMMITTED))
def test_export_has_committed_structure(tmp_path, layout):
    """Nodes, attributes, inputs, outputs and initializer names, shapes and dtypes as committed: tells
    a change of the graph from a change of the weights."""
    out, committed = export_seeded(tmp_path, layout)
    problem = modelcmp.structure_difference(onnx.load(out), onnx.load(committed))
    assert problem is None, problem


def test_fast_export_flag(tmp_path):
    out = export.export(seeded.seeded_net(0, 151), tmp_path / "fast.onnx", 151, "seeded, seed 0", layout="fast")
    model = onnx.load(out)
    assert "fast layout" in model.doc_string


@pytest.mark.skipif(not (CHECKPOINT.exists() and KITTI_IMGS.exists()), reason="../shared is absent")
def test_fast_layout_equals_plain_on_paper_checkpoint():
    params = graph.params_from_net(bevnet.load_checkpoint(CHECKPOINT))
    imgs = [(n, reference.read_gray(KITTI_IMGS / n)) for n in ("000000.png", "001500.png", "003000.png", "004500.png")]
    worst, cos = compare(params, imgs)
    print(f"paper checkpoint: fast vs plain max abs diff {worst:.2e}, 1 - min cosine {1 - cos:.1e}")
    assert cos >= 0.99999


def test_fast_layout_agrees_with_reference_path_on_seeded_weights():
    net = seeded.seeded_net(0)
    sess = session(layouts.build(graph.params_from_net(net), layout="fast"))
    worst = 0.0
    for _, img in images()[:4]:
        worst = max(worst, np.abs(run(sess, img) - reference.forward(net, img)["descriptor"]).max())
    print(f"seeded weights: max abs difference fast export vs reference {worst:.3e}")
    assert worst <= 1e-5
