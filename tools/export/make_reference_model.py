"""Make the shipped reference model and its fixtures (all from our own seed and synthetic images).

    python3 tools/export/make_reference_model.py [--models models]

Writes models/bevplace-ref.onnx and models/fixtures/bevplace-ref/: input PNGs (an empty image, a
saturated one, synthetic scenes and a 90-degree-rotated pair), expected.npy (float32 [k, 8192], the
PyTorch reference path's descriptors) and manifest.json.

    python3 tools/export/make_reference_model.py --fast [--models models]

writes only the fast layout of the same weights (tools/export/graph_fast.py), <models>/bevplace-ref-fast.onnx,
the model the shipped configs and demo map use, and checks it against the committed fixtures with
onnxruntime; the other committed files stay untouched.
"""

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import export  # noqa: E402
import reference  # noqa: E402
import seeded  # noqa: E402
import synth  # noqa: E402

SEED = 0
SIZE = 151


def fixture_images():
    """(name, uint8 image) pairs of the fixture set."""
    scene = synth.bev_image(424242, SIZE)
    return [
        ("empty", np.zeros((SIZE, SIZE), np.uint8)),
        ("saturated", np.full((SIZE, SIZE), 255, np.uint8)),
        ("scene_a", scene),
        ("scene_a_rot90", np.ascontiguousarray(np.rot90(scene))),
        ("scene_b", synth.bev_image(515151, SIZE)),
        ("scene_c", synth.bev_image(616161, SIZE)),
    ]


def make_fast(net, models):
    """The fast layout of the reference weights, checked against the committed fixtures."""
    import onnxruntime as ort

    source = f"seeded reference weights, seed {SEED}"
    out = export.export(net, models / "bevplace-ref-fast.onnx", SIZE, source, "fast")
    fixtures = models / "fixtures" / "bevplace-ref"
    manifest = json.loads((fixtures / "manifest.json").read_text())
    expected = np.load(fixtures / manifest["expected"])
    sess = ort.InferenceSession(str(out))
    worst = 0.0
    for i, name in enumerate(manifest["images"]):
        gray = reference.read_gray(fixtures / name)
        got = sess.run(None, {"bev": gray[None, None].astype(np.float32)})[0][0]
        worst = max(worst, float(np.abs(got - expected[i]).max()))
    print(f"wrote {out}; max abs difference to the fixtures {worst:.2e}")
    if worst > 1e-5:
        raise SystemExit("fast layout does not reproduce the fixtures")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="models", help="models folder")
    ap.add_argument("--fast", action="store_true", help="write only the fast layout, <models>/bevplace-ref-fast.onnx")
    args = ap.parse_args()
    models = Path(args.models)
    net = seeded.seeded_net(SEED, SIZE)
    if args.fast:
        make_fast(net, models)
        return
    onnx_path = export.export(net, models / "bevplace-ref.onnx", SIZE, f"seeded reference weights, seed {SEED}")
    fixtures = models / "fixtures" / "bevplace-ref"
    fixtures.mkdir(parents=True, exist_ok=True)
    names, descs = [], []
    for name, img in fixture_images():
        cv2.imwrite(str(fixtures / f"{name}.png"), img)
        assert np.array_equal(reference.read_gray(fixtures / f"{name}.png"), img)
        descs.append(reference.forward(net, img)["descriptor"])
        names.append(f"{name}.png")
    np.save(fixtures / "expected.npy", np.stack(descs).astype(np.float32))
    manifest = {
        "model": onnx_path.name,
        "images": names,
        "expected": "expected.npy",
        "made_by": "python3 tools/export/make_reference_model.py (PyTorch reference path, seed 0)",
    }
    (fixtures / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {onnx_path} and {len(names)} fixtures in {fixtures}")


if __name__ == "__main__":
    main()
