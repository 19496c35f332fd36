"""The drjit backend's hand-written backward has branches per Dr.Jit backend: on LLVM the per-face
gradients go through packets into per-thread copies (``arrays.face_mode`` = ``ReduceMode.Expand``,
padded stride-12 targets) and the surface texels through per-face runs (``backward._is_llvm``); on
CUDA every per-face sum runs over the face's lanes in lane order (``backward.face_runs``, with
uncontended atomics into the texels), and ``FACE_RUNS=False`` gives plain atomic scatters
(``SCATTER_MODE``). A CPU machine would otherwise never run the CUDA branches, so here they are
forced on the LLVM backend and must give the LLVM branches' result (the same sums in another
order: equal to float rounding), in modes that scatter into corners, depths, vertex and surface
colours; the runs must also repeat their gradients bit for bit."""

from __future__ import annotations

import pytest
import torch

import renderers
from tests.helpers import random_soup, random_textures, rgba_and_grads
from tests.test_cpu_kernel_paths import _scene, _settings

drjit_ok = renderers.available().get("drjit") == "available"
pytestmark = pytest.mark.skipif(not drjit_ok, reason="drjit backend unavailable")

MODES = [("euclidean", "prod", "softmax", "surface", False), ("barycentric", "sum", "softmax", "vertex", True),
         ("euclidean", "hard", "hard", "vertex", False), ("hard", "prod", "softmax", "surface", True),
         ("euclidean", "sum", "softmax", "vertex", True), ("euclidean", "prod", "hard", "vertex", False),
         ("euclidean", "sum", "hard", "surface", True)]  # fmt: skip
# branch -> (backward._is_llvm forced False, backward.FACE_RUNS)
BRANCHES = {"cuda": (True, None), "cuda-atomics": (True, False), "llvm-runs": (False, True)}


def _grads(mode, dtype):
    s = _settings(mode, image_size=(37, 41))
    fv, tex = _scene(2, 40, mode[3], dtype, seed=11)
    upstream = torch.rand((2, 4, 37, 41), generator=torch.Generator().manual_seed(3), dtype=dtype)
    return rgba_and_grads("drjit", fv, tex, s, upstream)


def _force(monkeypatch, branch):
    """Set the branch up and count the calls of the fixed-order sums (``_sum_by_runs``)."""
    import drjit as dr

    from renderers.backends.drjit import arrays, backward, freeze

    assert arrays.face_mode(arrays.types_for("cpu", False)) == dr.ReduceMode.Expand, "LLVM branch changed"
    monkeypatch.setattr(backward, "FACE_RUNS", None)  # whatever VMR_DRJIT_FACE_RUNS says
    assert not backward.face_runs(arrays.types_for("cpu", False)), "LLVM default changed"
    monkeypatch.setattr(freeze, "FREEZE", False)  # trace every call: a replayed recording would keep the branch
    not_llvm, runs = BRANCHES[branch]
    if not_llvm:
        monkeypatch.setattr(backward, "face_mode", lambda t: arrays.SCATTER_MODE)
        monkeypatch.setattr(backward, "_is_llvm", lambda t: False)
    monkeypatch.setattr(backward, "FACE_RUNS", runs)
    calls = []
    original = backward._sum_by_runs
    monkeypatch.setattr(backward, "_sum_by_runs", lambda *a: calls.append(1) or original(*a))
    return calls


@pytest.mark.parametrize("branch", list(BRANCHES))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("mode", MODES, ids=lambda m: "-".join(map(str, m)))
def test_cuda_branches_match_llvm_branch(mode, dtype, branch, monkeypatch):
    renderers.registry.get("drjit")
    from renderers.backends.drjit import backward, freeze

    monkeypatch.setattr(freeze, "FREEZE", False)
    monkeypatch.setattr(backward, "FACE_RUNS", False)  # the reference: LLVM's scatter-adds
    out_ref, ga_ref, gt_ref = _grads(mode, dtype)
    calls = _force(monkeypatch, branch)
    out, ga, gt = _grads(mode, dtype)
    hand = backward.supported(_settings(mode))
    assert bool(calls) == (hand and branch != "cuda-atomics"), "the branch under test did not run"
    assert ga_ref.abs().max() > 0 and gt_ref.abs().max() > 0, "vacuous: no gradient reached the faces"
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(out, out_ref, rtol=0, atol=tol)  # the forward sums by atomics too
    for name, g, ref in (("corners", ga, ga_ref), ("textures", gt, gt_ref)):
        err = ((g - ref).abs().max() / ref.abs().max()).item()
        assert err <= tol, f"{name}: the {branch} branch differs from the LLVM one by {err:.3g} (relative)"


@pytest.mark.parametrize("branch", ["cuda", "llvm-runs"])
@pytest.mark.parametrize("channels,rgb_mode", [("rgba", "softmax"), ("rgba", "hard"), ("alpha", "softmax")])
@pytest.mark.parametrize("texture_type", ["surface", "vertex"])
def test_face_runs_repeat_gradients_bit_for_bit(texture_type, channels, rgb_mode, branch, monkeypatch):
    """Backward passes of one forward call (what gradcheck's reentrancy check runs) give the same
    bits in the fixed-order branch, on a float32 scene spread over several threads (many
    faces per pixel, many pixels per face), with and without texture gradients; and the
    declared reentrancy (``Backend.reentrant``) says so for this device."""
    import drjit as dr

    handle = renderers.registry.get("drjit")
    calls = _force(monkeypatch, branch)
    threads = dr.thread_count()
    dr.set_thread_count(3)
    try:
        s = renderers.RasterSettings(image_size=64, sigma=1e-3, gamma=1e-2, texture_type=texture_type,
                                     channels=channels, rgb_mode=rgb_mode)  # fmt: skip
        fv, tex = _scene(3, 120, texture_type, torch.float32, seed=5)
        a = fv.clone().requires_grad_(True)
        inputs = (a,) if s.alpha_only else (a, tex.clone().requires_grad_(True))
        out = renderers.rasterize(a, None if s.alpha_only else inputs[1], s, renderer="drjit")
        upstream = torch.rand(out.shape, generator=torch.Generator().manual_seed(2))
        runs = [torch.autograd.grad(out, inputs, upstream, retain_graph=True) for _ in range(3)]
    finally:
        dr.set_thread_count(threads)
    assert len(calls) == 3, "the fixed-order sums did not run"
    assert runs[0][0].abs().max() > 0
    for other in runs[1:]:
        for x, y in zip(runs[0], other):
            assert torch.equal(x, y), "a second backward pass of one forward gave other bits"
    if branch == "llvm-runs":
        assert "cpu" in handle.reentrant(s)


@pytest.mark.parametrize("mode", [m for m in MODES if m[0] == "euclidean" and m[1] != "hard"],
                         ids=lambda m: "-".join(map(str, m)))  # fmt: skip
def test_face_runs_gradcheck_with_zero_reentrancy_tolerance(mode, monkeypatch):
    """The conformance suite's gradcheck as it runs on CUDA (``nondet_tol`` 0 where
    ``Backend.reentrant`` names the device), here on the LLVM backend with the fixed-order sums."""
    handle = renderers.registry.get("drjit")
    _force(monkeypatch, "llvm-runs")
    s = _settings(mode, image_size=(7, 9)).replace(sigma=4e-3, gamma=3e-2)
    assert "cpu" in handle.reentrant(s)
    fv = random_soup(b=1, f=3, seed=11, span=0.8).requires_grad_(True)  # the conformance suite's scene
    tex = random_textures(fv, s, r=2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: renderers.rasterize(a, b, s, renderer="drjit"), (fv, tex), eps=1e-6,
                                    atol=1e-6, rtol=1e-4, fast_mode=True, nondet_tol=0.0)  # fmt: skip
