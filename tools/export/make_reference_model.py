"""Make the shipped reference model and its fixtures (all from our own seed and synthetic images).

    python3 tools/export/make_reference_model.py [--models models]

Writes models/bevplace-ref.onnx and models/fixtures/bevplace-ref/: input PNGs (an empty image, a
saturated one, synthetic scenes and a 90-degree-rotated pair), expected.npy (float32 [k, 8192], the
PyTorch reference path's descriptors) and manifest.json.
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


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="models", help="models folder")
    args = ap.parse_args()
    models = Path(args.models)
    net = seeded.seeded_net(SEED, SIZE)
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
