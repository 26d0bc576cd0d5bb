"""The split layout (graph_split.py) against the fast graph: same descriptors up to float rounding
(onnxruntime), its files and manifest as the Rust loader reads them."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

import bevnet
import geometry
import graph
import graph_split
import layouts
import reference
import seeded
from test_fast import CHECKPOINT, KITTI_IMGS, images, run, session

ROOT = Path(__file__).resolve().parents[2]
TOLERANCE = 1e-5


def sessions(parts):
    return {
        "extract": [session(m) for m in parts["extract"]],
        "sample": [session(m) for m in parts["sample"]],
        "group": session(parts["group"]),
        "head": session(parts["head"]),
    }


def compare(params, imgs, lanes, size=151):
    fast = session(layouts.build(params, size, size, layout="fast"))
    split = sessions(graph_split.build(params, size, size, lanes=lanes))
    worst = 0.0
    for name, img in imgs:
        a, b = run(fast, img).astype(np.float64), graph_split.run(split, img).astype(np.float64)
        diff = np.abs(a - b).max()
        print(f"{name}, {lanes} lanes: max abs diff {diff:.2e}")
        assert diff <= TOLERANCE, name
        worst = max(worst, diff)
    return worst


@pytest.mark.parametrize("lanes", [2, 3, 4])
def test_split_equals_fast_on_seeded_weights(lanes):
    params = graph.params_from_net(seeded.seeded_net(0, 151))
    compare(params, images()[:4], lanes)


@pytest.mark.skipif(not (CHECKPOINT.exists() and KITTI_IMGS.exists()), reason="../shared is absent")
def test_split_equals_fast_on_paper_checkpoint():
    params = graph.params_from_net(bevnet.load_checkpoint(CHECKPOINT))
    imgs = [(n, reference.read_gray(KITTI_IMGS / n)) for n in ("000000.png", "003000.png")]
    compare(params, imgs, 2)


def test_lanes_share_the_warps_evenly():
    warps = geometry.warps(151, 151)
    lanes = graph_split.lane_warps(warps, 2)
    assert sorted(sum(lanes, [])) == list(range(25))
    load = [sum(warps[i].height * warps[i].width for i in lane) for lane in lanes]
    assert abs(load[0] - load[1]) <= 0.02 * sum(load), load


def test_split_export_writes_manifest_and_parts(tmp_path):
    out = tmp_path / "split"
    subprocess.run([sys.executable, str(ROOT / "tools/export/export.py"), "--split", "2", "--out", str(out)], check=True)
    manifest = json.loads((out / "split.json").read_text())
    assert manifest["format"] == graph_split.FORMAT and manifest["lanes"] == 2
    parts = manifest["extract"] + manifest["sample"] + [manifest["group"], manifest["head"]]
    assert len(parts) == 6
    for part in parts:
        assert hashlib.sha256((out / part["file"]).read_bytes()).hexdigest() == part["sha256"]
    ort.InferenceSession(str(out / manifest["head"]["file"]))


def test_split_refuses_bad_lanes(tmp_path):
    with pytest.raises(ValueError):
        graph_split.build(graph.params_from_net(seeded.seeded_net(0, 151)), lanes=0)
    done = subprocess.run(
        [sys.executable, str(ROOT / "tools/export/export.py"), "--split", "2", "--fast", "--out", str(tmp_path / "x")],
        capture_output=True,
    )
    assert done.returncode != 0
