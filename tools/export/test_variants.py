"""Cheaper variants of the fast graph (geometry.Variant) against the authors' steps computed the same
cheaper way (reference.forward with the variant), and the default variant against the paper graph."""

import numpy as np
import onnxruntime as ort
import pytest

import geometry
import graph
import graph_fast
import reference
import seeded
import synth

VARIANTS = [
    geometry.Variant(keypoint_step=7),
    geometry.Variant(crop=121),
    geometry.Variant(first_scale=1),
    geometry.Variant(keypoint_step=10, crop=101, first_scale=2),
]


@pytest.fixture(scope="module")
def net():
    return seeded.seeded_net(0, 151)


def describe(model, gray):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    sess = ort.InferenceSession(model.SerializeToString(), options)
    return sess.run(None, {"bev": gray[None, None].astype(np.float32)})[0][0].astype(np.float64)


def test_default_variant_is_the_paper_graph(net):
    params = graph.params_from_net(net)
    plain = graph_fast.build(params, 151, 151)
    default = graph_fast.build(params, 151, 151, variant=geometry.Variant())
    assert plain.SerializeToString() == default.SerializeToString()


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: v.describe())
def test_variant_matches_the_authors_steps_done_the_same_way(net, variant):
    gray = synth.bev_image(7, 151)
    want = reference.forward(net, gray, variant)["descriptor"].astype(np.float64)
    got = describe(graph_fast.build(graph.params_from_net(net), 151, 151, variant=variant), gray)
    paper = reference.forward(net, gray)["descriptor"].astype(np.float64)
    diff = np.abs(got - want).max()
    print(f"{variant.describe()}: max abs diff {diff:.2e}, cosine to the paper's {got @ paper:.4f}")
    assert diff <= 1e-5
    assert abs(np.linalg.norm(got) - 1.0) < 1e-5
    assert got @ paper < 0.9999, "a variant that computes less cannot give the paper's descriptor"


@pytest.mark.parametrize(
    "variant", [geometry.Variant(keypoint_step=1), geometry.Variant(crop=200), geometry.Variant(first_scale=4)]
)
def test_invalid_variants_are_refused(net, variant):
    with pytest.raises(ValueError):
        graph_fast.build(graph.params_from_net(net), 151, 151, variant=variant)
