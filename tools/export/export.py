"""Export a BEVPlace checkpoint (or the seeded reference weights) to one ONNX graph.

    python3 tools/export/export.py --checkpoint CKPT --out OUT.onnx [--size 151]
    python3 tools/export/export.py --out OUT.onnx [--seed 0]      # seeded reference weights

--fast writes the fast layout (graph_fast.py: the same descriptors up to float rounding, several
times faster group CNN in tract); without it the plain layout the committed models use.
--split LANES writes the fast layout as parts run side by side on LANES threads (graph_split.py)
into the folder --out (split.json and the parts; give the folder as the model).
--keypoint-step, --crop and --first-scale (fast layout only) write a cheaper variant of the paper's
graph with the same weights, input and output (geometry.Variant; their recall: docs/model.md).
"""

import argparse
import hashlib
import sys
from pathlib import Path

import onnx

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bevnet  # noqa: E402
import geometry  # noqa: E402
import graph  # noqa: E402
import graph_fast  # noqa: E402
import graph_split  # noqa: E402
import layouts  # noqa: E402
import seeded  # noqa: E402


def export(net, out, size, source, layout="plain", variant=None):
    """Write the ONNX model of net for size x size images (fast layout: of a geometry.Variant);
    returns the written path."""
    doc = f"BEVPlace descriptor; weights: {source}"
    if layout != "plain":
        doc += f"; {layout} layout"
    params = graph.params_from_net(net)
    if variant is not None and not variant.is_paper():
        doc += f"; variant: {variant.describe()}"
        model = graph_fast.build(params, size, size, doc=doc, variant=variant)
    else:
        model = layouts.build(params, size, size, doc=doc, layout=layout)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, out)
    return out


def export_split(net, out, size, source, lanes):
    """Write the split model of net into the folder out; returns the manifest's path."""
    doc = f"BEVPlace descriptor; weights: {source}; split layout, {lanes} lanes"
    parts = graph_split.build(graph.params_from_net(net), size, size, doc=doc, lanes=lanes)
    return graph_split.save(parts, out, doc)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", help="torch.save checkpoint with the authors' state_dict keys")
    ap.add_argument("--out", required=True, help="ONNX file to write")
    ap.add_argument("--size", type=int, default=151, help="BEV image height and width in pixels")
    ap.add_argument("--seed", type=int, default=0, help="seed of the reference weights (without --checkpoint)")
    ap.add_argument("--fast", action="store_true", help="write the fast layout (graph_fast.py)")
    ap.add_argument("--split", type=int, metavar="LANES", help="write the split layout for LANES threads (1 to 8)")
    ap.add_argument("--keypoint-step", type=int, default=geometry.KEYPOINT_STEP, help="pixels between keypoints")
    ap.add_argument("--crop", type=int, help="use only the centre CROP x CROP pixels of the image")
    ap.add_argument("--first-scale", type=int, default=0, help="drop the warps of the scales before this index")
    args = ap.parse_args()
    if args.split is not None and (args.fast or not 1 <= args.split <= 8):
        ap.error("--split takes 1 to 8 lanes and excludes --fast")
    if args.size < 32:
        ap.error("--size must be at least 32 pixels")
    variant = geometry.Variant(args.keypoint_step, args.crop, args.first_scale)
    if not variant.is_paper() and not args.fast:
        ap.error("--keypoint-step, --crop and --first-scale need --fast")
    try:
        variant.validate(args.size, args.size)
    except ValueError as e:
        ap.error(str(e))
    if args.checkpoint:
        net = bevnet.load_checkpoint(args.checkpoint)
        digest = hashlib.sha256(Path(args.checkpoint).read_bytes()).hexdigest()[:16]
        source = f"checkpoint {Path(args.checkpoint).name} sha256:{digest}"
    else:
        net = seeded.seeded_net(args.seed, args.size)
        source = f"seeded reference weights, seed {args.seed}"
    size = f"[1, 1, {args.size}, {args.size}]"
    if args.split is not None:
        path = export_split(net, args.out, args.size, source, args.split)
        total = sum(p.stat().st_size for p in path.parent.glob("*.onnx"))
        print(f"wrote {path} and its parts ({total} bytes): {source}, split layout, {args.split} lanes, input {size}")
        return
    layout = "fast" if args.fast else "plain"
    path = export(net, args.out, args.size, source, layout, variant)
    kind = f"{layout} layout" + ("" if variant.is_paper() else f", variant: {variant.describe()}")
    print(f"wrote {path} ({path.stat().st_size} bytes): {source}, {kind}, input {size}")


if __name__ == "__main__":
    main()
