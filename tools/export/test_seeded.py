"""The seeded reference weights do not depend on the CPU: NetVLAD's initialisation is far from float64
rounding, decides near ties exactly, and comes out the same under emulated AVX2 and SSE4 CPUs."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import local64
import reference
import seeded
import synth

HERE = Path(__file__).resolve().parent
# Largest float64 difference of NetVLAD's initialisation between emulated CPUs (relative to a row's
# scale, 9.1e-16 measured); seed 0 must be 10x further from a k-means tie and a float32 boundary.
FLOAT64_NOISE = 1e-15
# Emulated CPUs: every SIMD dispatch of PyTorch (ATen, oneDNN, MKL), OpenCV, numpy and OpenBLAS
# limited to AVX2 (the CPU of issue #16) or SSE4. No-ops where the CPU lacks the features anyway.
EMULATIONS = {
    "avx2": {
        "ATEN_CPU_CAPABILITY": "avx2",
        "DNNL_MAX_CPU_ISA": "AVX2",
        "MKL_ENABLE_INSTRUCTIONS": "AVX2",
        "OPENCV_CPU_DISABLE": "AVX512-SKX,AVX512-CLX,AVX_VNNI",
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Haswell",
    },
    "sse4": {
        "ATEN_CPU_CAPABILITY": "default",
        "DNNL_MAX_CPU_ISA": "SSE41",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
        "OPENCV_CPU_DISABLE": "AVX512-SKX,AVX512-CLX,AVX_VNNI,AVX2,FMA3,AVX",
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Nehalem",
    },
}
# Run under an emulation: NetVLAD's initialisation from the given convolutions, as float32.
CHILD = """
import sys
import numpy as np, torch
sys.path.insert(0, sys.argv[1])
import seeded
net = seeded.he_normal_net(0)
net.load_state_dict(torch.load(sys.argv[2]), strict=False)
centres, weights, _ = seeded.netvlad_init(net, 0, 151)
np.savez(sys.argv[3], centres=centres.astype(np.float32), weights=weights.astype(np.float32))
print("torch CPU capability", torch.backends.cpu.get_cpu_capability())
"""


def test_init_is_far_from_float64_rounding():
    margins = seeded.init_margins(0, 151)
    print(f"seed 0 margins: {margins}")
    assert margins["kmeans_tie"] >= 10 * FLOAT64_NOISE
    assert margins["rounding"] >= 10 * FLOAT64_NOISE


@pytest.mark.parametrize("cpu", sorted(EMULATIONS))
def test_netvlad_init_is_the_same_on_emulated_cpu(tmp_path, cpu):
    """He-normal convolutions given (torch's float32 normal_ differs without AVX2, see seeded.py)."""
    net = seeded.seeded_net(0, 151)
    torch.save({k: v for k, v in net.state_dict().items() if not k.startswith("netvlad.")}, tmp_path / "conv.pt")
    env = dict(os.environ, **EMULATIONS[cpu])
    cmd = [sys.executable, "-c", CHILD, str(HERE), str(tmp_path / "conv.pt"), str(tmp_path / "init.npz")]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    print(done.stdout.strip())
    got = np.load(tmp_path / "init.npz")
    want = {
        "centres": net.netvlad.centroids.detach().numpy(),
        "weights": net.netvlad.conv.weight.detach().numpy()[:, :, 0, 0],
    }
    for name, w in want.items():
        diff = np.abs(got[name].astype(np.float64) - w).max()
        assert np.array_equal(got[name], w), f"{cpu}: {name} differs, max abs diff {diff:.2e}"


def test_near_ties_are_decided_exactly():
    """Points on the bisector of two centres, moved off it by ~1e-16: the matrix product's rounding
    would decide them; seeded.assign takes exact_sq_distances' answer."""
    rng = np.random.default_rng(7)
    centres = rng.normal(size=(4, 128))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    centres[2:] *= 3.0  # far away
    mid, axis = (centres[0] + centres[1]) / 2, centres[0] - centres[1]
    side = rng.normal(size=(200, 128))
    side -= (side @ axis)[:, None] * axis / (axis @ axis)
    x = mid + 0.3 * side / np.linalg.norm(side, axis=1, keepdims=True)
    x += rng.uniform(-1e-16, 1e-16, (200, 1)) * axis
    label, gap = seeded.assign(x, centres)
    assert gap < seeded.NEAR_TIE
    exact = [seeded.exact_sq_distances(p, centres).argmin() for p in x]
    assert label.tolist() == exact
    assert set(exact) == {0, 1}


def test_rounding_margin():
    f = np.float32(0.75)
    half_ulp = (np.float64(np.nextafter(f, np.float32(1))) - np.float64(f)) / 2
    assert seeded.rounding_margin([[0.75, 1.5]]) == pytest.approx(half_ulp / 1.5)
    assert seeded.rounding_margin([[0.75 + half_ulp, 1.5]]) == 0.0


def test_float64_local_features_match_reference_path():
    net = seeded.seeded_net(0, 151)
    img = synth.bev_image(10_000, 151)
    got = local64.local_features(net, img)
    assert got.dtype == np.float64
    assert np.abs(got - reference.forward(net, img)["local_features"]).max() <= 1e-5
