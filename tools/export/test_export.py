"""The export path (ONNX graph, run by onnxruntime) against the reference path (cv2 + torch), and the
reference path against the authors' outputs in ../shared/reference (skipped when absent)."""

import json
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import torch

import bevnet
import geometry
import graph
import reference
import seeded
import synth

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"
CHECKPOINT = SHARED / "checkpoints" / "bevplace_paper_kitti.pth.tar"
needs_shared = pytest.mark.skipif(not (SHARED / "reference" / "manifest.json").exists(), reason="../shared is absent")


def session(model):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return ort.InferenceSession(model.SerializeToString(), options)


def run_onnx(sess, gray):
    return sess.run(None, {"bev": gray[None, None].astype(np.float32)})[0][0]


@pytest.fixture(scope="module")
def paper_net():
    if not CHECKPOINT.exists():
        pytest.skip("../shared checkpoint is absent")
    return bevnet.load_checkpoint(CHECKPOINT)


def test_warp_table_matches_opencv():
    rng = np.random.default_rng(1)
    img = rng.uniform(-500, 600, (40, 37)).astype(np.float32)
    for warp in geometry.warps(40, 37):
        want = cv2.warpAffine(
            img, warp.matrix, (warp.width, warp.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
            borderValue=127.0,
        )
        idx, wt = geometry.warp_table(warp, 40, 37)
        got = (img.reshape(-1)[idx] * wt).sum(0) + 127.0 * (1 - wt.sum(0))
        assert np.abs(got.reshape(want.shape) - want).max() < 1e-3


def test_export_path_agrees_with_reference_path_on_seeded_weights():
    net = seeded.seeded_net(0)
    sess = session(graph.build(graph.params_from_net(net)))
    worst = 0.0
    images = [np.zeros((151, 151), np.uint8), np.full((151, 151), 255, np.uint8)]
    images += [synth.bev_image(s) for s in (3, 4)]
    for img in images:
        worst = max(worst, np.abs(run_onnx(sess, img) - reference.forward(net, img)["descriptor"]).max())
    print(f"seeded weights: max abs difference export vs reference {worst:.3e}")
    assert worst <= 1e-5


def test_committed_model_reproduces_its_fixtures():
    fixtures = ROOT / "models" / "fixtures" / "bevplace-ref"
    manifest = json.loads((fixtures / "manifest.json").read_text())
    expected = np.load(fixtures / manifest["expected"])
    sess = ort.InferenceSession(str(ROOT / "models" / manifest["model"]))
    for i, name in enumerate(manifest["images"]):
        got = run_onnx(sess, reference.read_gray(fixtures / name))
        assert np.abs(got - expected[i]).max() <= 1e-5, name


def test_other_image_size_exports():
    net = seeded.seeded_net(0, 96)
    sess = session(graph.build(graph.params_from_net(net), 96, 96))
    img = synth.bev_image(9, 96)
    assert np.abs(run_onnx(sess, img) - reference.forward(net, img)["descriptor"]).max() <= 1e-5


def test_checkpoint_with_wrong_keys_is_refused(tmp_path):
    state = bevnet.BEVPlaceNet().state_dict()
    del state["netvlad.centroids"]
    torch.save({"state_dict": state}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="does not fit"):
        bevnet.load_checkpoint(tmp_path / "bad.pth")


@needs_shared
@pytest.mark.parametrize("dataset", ["KITTI", "KITTIRot"])
def test_reference_path_reproduces_authors_intermediates(paper_net, dataset):
    ref = SHARED / "reference"
    gray = reference.read_gray(SHARED / "datasets" / "kitti_bev" / dataset / "00" / "imgs" / "000000.png")
    out = reference.forward(paper_net, gray)
    for k in range(25):
        want = np.load(ref / f"{dataset}_00_000000_warp{k:02d}.npy")
        assert want.shape == out["warps"][k].shape
        assert np.abs(want - out["warps"][k]).max() <= 1e-5
    assert np.abs(np.load(ref / f"{dataset}_00_000000_keypoints.npy") - out["keypoints"]).max() <= 1e-5
    assert np.abs(np.load(ref / f"{dataset}_00_000000_group_features.npy") - out["group_features"]).max() <= 1e-4
    assert np.abs(np.load(ref / f"{dataset}_00_000000_local_features.npy") - out["local_features"]).max() <= 1e-5


@needs_shared
@pytest.mark.parametrize("dataset", ["KITTI", "KITTIRot"])
def test_both_paths_reproduce_authors_descriptors(paper_net, dataset):
    names = json.loads((SHARED / "reference" / "manifest.json").read_text())[dataset]
    want = np.load(SHARED / "reference" / f"{dataset}_00_descriptors.npy")
    sess = session(graph.build(graph.params_from_net(paper_net)))
    ref_cos, exp_diff = [], 0.0
    for i, name in enumerate(names[::4]):
        gray = reference.read_gray(SHARED / "datasets" / "kitti_bev" / dataset / "00" / "imgs" / name)
        r = reference.forward(paper_net, gray)["descriptor"].astype(np.float64)
        e = run_onnx(sess, gray).astype(np.float64)
        w = want[i * 4].astype(np.float64)
        ref_cos.append(r @ w / np.linalg.norm(r) / np.linalg.norm(w))
        exp_diff = max(exp_diff, np.abs(e - r).max())
    print(f"{dataset}: reference path min cosine to authors {min(ref_cos):.9f}, export vs reference {exp_diff:.3e}")
    assert min(ref_cos) >= 0.99999
    assert exp_diff <= 1e-5
