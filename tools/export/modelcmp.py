"""Compare ONNX models in short messages: digests, the first differing byte, the graph structure and
the initializers' values (a test never asserts on megabytes of bytes, whose diff takes minutes)."""

import hashlib

import numpy as np
import onnx
from onnx import helper, numpy_helper

SHOWN = 5  # differing initializers named in a message


def first_difference(a, b):
    """Offset of the first byte where a and b differ (len of the shorter if one is a prefix), or None."""
    n = min(len(a), len(b))
    diff = np.flatnonzero(np.frombuffer(a, np.uint8, n) != np.frombuffer(b, np.uint8, n))
    if diff.size:
        return int(diff[0])
    return None if len(a) == len(b) else n


def _attribute(attr):
    value = helper.get_attribute_value(attr)
    if isinstance(value, onnx.TensorProto):
        return ("tensor", tuple(value.dims), value.data_type, hashlib.sha256(value.SerializeToString()).hexdigest())
    if isinstance(value, list):
        return tuple(value)
    return value


def _value_info(v):
    t = v.type.tensor_type
    return (v.name, t.elem_type, tuple(d.dim_value or d.dim_param for d in t.shape.dim))


def structure(model):
    """Everything of the model but the initializers' values, as a list of comparable entries."""
    g = model.graph
    out = [("ir_version", model.ir_version), ("producer", model.producer_name), ("doc", model.doc_string)]
    out += [("opset", o.domain, o.version) for o in model.opset_import]
    out += [("input",) + _value_info(v) for v in g.input] + [("output",) + _value_info(v) for v in g.output]
    out += [("initializer", t.name, tuple(t.dims), t.data_type) for t in g.initializer]
    for n in g.node:
        attrs = tuple((a.name, _attribute(a)) for a in n.attribute)
        out.append(("node", n.name, n.op_type, n.domain, tuple(n.input), tuple(n.output), attrs))
    return out


def structure_difference(a, b):
    """The first entry where two models' structures differ, as a short string, or None."""
    sa, sb = structure(a), structure(b)
    for i, (x, y) in enumerate(zip(sa, sb)):
        if x != y:
            return f"entry {i}: {str(x)[:200]} != {str(y)[:200]}"
    if len(sa) != len(sb):
        return f"{len(sa)} entries != {len(sb)}"
    return None


def initializer_differences(a, b):
    """[(name, description)] of the initializers whose values differ between two models."""
    wa = {t.name: t for t in a.graph.initializer}
    wb = {t.name: t for t in b.graph.initializer}
    out = [(n, "only in the first") for n in wa if n not in wb] + [(n, "only in the second") for n in wb if n not in wa]
    for name in wa.keys() & wb.keys():
        if wa[name].SerializeToString() == wb[name].SerializeToString():
            continue
        x, y = numpy_helper.to_array(wa[name]), numpy_helper.to_array(wb[name])
        if x.shape != y.shape or x.dtype != y.dtype:
            out.append((name, f"{x.dtype}{list(x.shape)} != {y.dtype}{list(y.shape)}"))
        else:
            diff = np.abs(x.astype(np.float64) - y.astype(np.float64)).max()
            out.append((name, f"max abs diff {diff:.3g}"))
    return sorted(out)


def mismatch(got, want):
    """None when the serialized models got and want (bytes) are identical, else a short report."""
    hg, hw = hashlib.sha256(got).hexdigest(), hashlib.sha256(want).hexdigest()
    if hg == hw:
        return None
    a, b = onnx.load_from_string(got), onnx.load_from_string(want)
    weights = initializer_differences(a, b)
    named = ", ".join(f"{n} ({d})" for n, d in weights[:SHOWN]) + (", ..." if len(weights) > SHOWN else "")
    return (
        f"sha256 {hg[:16]} != {hw[:16]}; sizes {len(got)} vs {len(want)}; first differing byte at offset "
        f"{first_difference(got, want)}; structure: {structure_difference(a, b) or 'the same'}; "
        f"{len(weights)} of {len(b.graph.initializer)} initializers differ" + (f": {named}" if weights else "")
    )
