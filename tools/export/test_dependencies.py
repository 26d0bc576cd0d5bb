"""The exporter's modules depend one way: graph.py knows neither graph_fast.py nor layouts.py,
graph_fast.py not layouts.py, and no module reads another's private (`_name`) attributes."""

import ast
from pathlib import Path

HERE = Path(__file__).resolve().parent
MODULES = {p.stem: ast.parse(p.read_text()) for p in HERE.glob("*.py")}


def imported(tree):
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names & MODULES.keys()


def test_layers():
    assert not imported(MODULES["graph"]) & {"graph_fast", "layouts"}
    assert "layouts" not in imported(MODULES["graph_fast"])
    assert {"graph", "graph_fast"} <= imported(MODULES["layouts"])


def test_no_private_names_across_modules():
    uses = [
        f"{name}.py: {node.value.id}.{node.attr}"
        for name, tree in MODULES.items()
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.attr.startswith("_")
        and not node.attr.startswith("__") and node.value.id in imported(tree)
    ]
    assert uses == []
