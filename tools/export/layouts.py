"""The export graph's layouts by name: "plain" (graph.py, the authors' operators) and "fast"
(graph_fast.py, the same maths arranged for tract). The one place that knows both."""

import graph
import graph_fast

LAYOUTS = {"plain": graph.build, "fast": graph_fast.build}


def build(params, height=151, width=151, doc="", layout="plain"):
    """The ONNX model of layout for images of height x width."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r} (known: {', '.join(LAYOUTS)})")
    return LAYOUTS[layout](params, height, width, doc)
