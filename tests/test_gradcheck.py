"""``vmr gradcheck``: its finite-difference rows agree with every correct backend on any mesh, they say
what they compared, and a deliberately wrong gradient still fails them."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import renderers
from renderers import registry
from vmr import gradcheck
from vmr.cli import main

F64 = torch.float64
AVAILABLE = [n for n, s in renderers.available().items() if s == "available"]
COW = Path(__file__).resolve().parents[2] / "shared" / "data" / "cow_mesh" / "cow.obj"
# the modes whose fd rows said DISAGREEMENT on meshes before the discrete choices were held fixed
MESH_MODES = ["softmax-prod-surface", "hard-rgb", "double-sided"]


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    """The torch backend on the 2-core machine shared with other jobs: 2 intra-op threads took 5x the wall
    time of 1 (icosphere, one mode: 31.6 s against 5.9 s under load); results do not depend on it."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def icosphere(tmp_path_factory) -> str:
    trimesh = pytest.importorskip("trimesh")
    path = tmp_path_factory.mktemp("mesh") / "ico.obj"
    trimesh.creation.icosphere().export(path)
    return str(path)


def _fd_rows(rows):
    return [r for r in rows if " vs fd " in r["pair"]]


# --- the difference quotients and the smoothness test, on functions with known answers ----------------


def test_central_differences_and_richardson_on_a_cubic():
    x, u = torch.tensor([0.3, -1.2], dtype=F64), torch.tensor([1.0, 2.0], dtype=F64)
    d_h, d_h2 = gradcheck.central_differences(lambda xs: [x_**3 for x_ in xs], x, u, 1e-2)
    exact = 3 * x**2 * u
    assert torch.allclose(gradcheck.richardson(d_h, d_h2), exact, rtol=1e-12, atol=1e-12)
    assert not torch.allclose(d_h, exact, rtol=1e-7, atol=0)  # the h^2 term Richardson removes


@pytest.mark.parametrize("offset", [0.0, 0.3e-6, -0.7e-6, 0.95e-6])
def test_smooth_flags_a_jump_and_a_kink_within_the_step(offset):
    """Element 0 is smooth, 1 jumps by 1e-9 at t = offset, 2 has a kink of slope 1 there; offset in [-h, h]."""
    fd = gradcheck.FD[F64]
    x, u = torch.zeros(3, dtype=F64), torch.ones(3, dtype=F64)

    def f(xs):
        return [torch.stack((torch.sin(t[0]), 0.5 + 1e-9 * (t[1] > offset).to(F64), (t[2] - offset).clamp(min=0)))
                for t in xs]

    d_h, d_h2 = gradcheck.central_differences(f, x, u, fd.step)
    ok = gradcheck.smooth(d_h, d_h2, fd)
    if offset == 0.0:  # a kink exactly at 0: both quotients give the mean slope (the measure-zero miss)
        assert ok.tolist() == [True, False, True]
    else:
        assert ok.tolist() == [True, False, False]


@pytest.mark.parametrize("backend", AVAILABLE)
def test_winner_unchanged_flags_a_swapped_winner(backend):
    """Two copies of one triangle at one depth; u moves copy 0 back and copy 1 forward: the winner is 1 at
    +h and 0 at -h on every covered pixel (RGB channels), and nothing changes where neither covers."""
    settings = renderers.RasterSettings(image_size=8, rgb_mode="hard")
    tri = torch.tensor([[-0.9, -0.9, 2.0], [0.9, -0.9, 2.0], [0.0, 0.9, 2.0]], dtype=F64)
    fv = tri.expand(1, 2, 3, 3).clone()
    u = torch.zeros_like(fv)
    u[0, 0, :, 2], u[0, 1, :, 2] = 1.0, -1.0
    same = gradcheck.winner_unchanged(backend, fv, u, 1e-6, settings)
    covered = renderers.zbuffer(fv, settings, renderer=backend)[1] >= 0
    assert covered.any() and not covered.all()
    assert torch.equal(same[:, :3], ~covered.unsqueeze(1).expand(-1, 3, -1, -1)) and same[:, 3].all()


# --- correct backends agree on the soup, an icosphere and the cow ------------------------------------


def test_soup_all_backends_agree_and_every_row_says_what_it_compared():
    rows, ok = gradcheck.run(AVAILABLE, None, F64, 16, 0)
    assert ok, gradcheck.format_table(rows)
    assert len(_fd_rows(rows)) == 2 * len(AVAILABLE) * len(gradcheck.MODES)
    for r in _fd_rows(rows):
        assert r["fwd_abs"] is None and r["grad_abs"] is None  # no nan columns
        assert r["compared"] + sum(r["dropped"].values()) == r["outputs"]
        assert r["nonzero"] > 0, r
    text = gradcheck.format_table(rows)
    assert "nan" not in text and "compared" in text


def test_icosphere_agrees_with_dropped_elements_reported(icosphere):
    rows, ok = gradcheck.run(AVAILABLE, icosphere, F64, 24, 0, MESH_MODES)
    assert ok, gradcheck.format_table(rows)
    pos = [r for r in _fd_rows(rows) if "positions" in r["pair"]]
    # the sphere's silhouette crosses the culling box and the facing test: some elements must drop,
    # and far fewer than are compared
    dropped = sum(sum(r["dropped"].values()) for r in pos)
    assert 0 < dropped < 0.05 * sum(r["compared"] for r in pos)


@pytest.mark.skipif(not COW.exists(), reason=f"no cow mesh at {COW}")
def test_cow_agrees():
    fast = [n for n in AVAILABLE if n != "torch"][:1] or ["torch"]  # the torch backend takes minutes on the cow
    rows, ok = gradcheck.run(fast, str(COW), F64, 24, 0, MESH_MODES)
    assert ok, gradcheck.format_table(rows)


def test_float32_soup_agrees():
    rows, ok = gradcheck.run(["torch"], None, torch.float32, 16, 0, ["softmax-prod-surface", "hard-rgb"])
    assert ok, gradcheck.format_table(rows)


# --- a deliberately wrong gradient fails -------------------------------------------------------------


class _Wrong(torch.autograd.Function):
    """Identity forward; backward scales the gradient and multiplies its largest-magnitude entry by ``bump``."""

    @staticmethod
    def forward(ctx, x, scale, bump):
        ctx.scale, ctx.bump = scale, bump
        return x.clone()

    @staticmethod
    def backward(ctx, g):
        g = g * ctx.scale
        flat = g.reshape(-1)
        flat[flat.abs().argmax()] *= ctx.bump
        return flat.view_as(g), None, None


class WrongGradient:
    """A Renderer whose forward is the torch backend's and whose gradient w.r.t. ``wrt`` ("positions" or
    "textures") is scaled by ``scale`` with its largest entry multiplied by ``bump``. Every other
    attribute of the protocol is the torch backend's."""

    name = "torch-wrong"

    def __init__(self, wrt: str, scale: float = 1.0, bump: float = 1.0):
        self.wrt, self.scale, self.bump = wrt, scale, bump

    def __getattr__(self, attr):
        return getattr(renderers.get("torch"), attr)

    def rasterize(self, face_vertices, textures, settings):
        if self.wrt == "positions":
            face_vertices = _Wrong.apply(face_vertices, self.scale, self.bump)
        else:
            textures = _Wrong.apply(textures, self.scale, self.bump)
        return renderers.get("torch").rasterize(face_vertices, textures, settings)


WRONG = [
    ("positions", dict(scale=1.01)),
    ("positions", dict(bump=1.05)),
    ("textures", dict(scale=1.01)),
    ("textures", dict(bump=1.05)),
]


@pytest.mark.parametrize("wrt, how", WRONG)
def test_wrong_gradient_disagrees_with_finite_differences(wrt, how):
    wrong = WrongGradient(wrt, **how)
    assert isinstance(wrong, renderers.Renderer)
    rows, ok = gradcheck.run([wrong], None, F64, 16, 0, ["softmax-prod-surface", "softmax-prod-vertex"])
    assert not ok
    for r in _fd_rows(rows):
        assert r["ok"] == (wrt not in r["pair"]), gradcheck.format_table(rows)


def test_wrong_float32_gradient_disagrees():
    rows, ok = gradcheck.run([WrongGradient("positions", scale=1.01)], None, torch.float32, 16, 0, ["softmax-prod-vertex"])
    assert not ok and [r["ok"] for r in _fd_rows(rows)] == [False, True], gradcheck.format_table(rows)


def test_wrong_gradient_disagrees_on_the_icosphere(icosphere):
    """Where elements are dropped, the gradient of the rest is still checked."""
    rows, ok = gradcheck.run([WrongGradient("positions", scale=1.01)], icosphere, F64, 24, 0, ["double-sided"])
    pos = [r for r in _fd_rows(rows) if "positions" in r["pair"]]
    assert not ok and not pos[0]["ok"] and sum(pos[0]["dropped"].values()) > 0, gradcheck.format_table(rows)


def test_cli_reports_disagreement(monkeypatch, capsys):
    name = "torch-wrong"
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # the registration ends with the test
    renderers.register(name, lambda: WrongGradient("positions", 1.01))
    args = ["gradcheck", "--renderers", f"torch,{name}", "--modes", "softmax-prod-vertex", "--image-size", "16"]
    assert main(args) == 1
    out = capsys.readouterr().out
    assert "DISAGREEMENT" in out and "torch-wrong vs fd (positions)" in out and "nan" not in out
    assert main(["gradcheck", "--renderers", "torch", "--modes", "softmax-prod-vertex", "--image-size", "16"]) == 0
    assert "all agree" in capsys.readouterr().out
