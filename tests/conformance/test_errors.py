"""Every bad input raises the documented error, naming the argument, before any backend code runs."""

import pytest
import torch

import renderers
from tests.helpers import random_soup


def _ok(dtype=torch.float32):
    fv = random_soup(b=1, f=2, dtype=dtype)
    return fv, torch.rand(1, 2, 4, 3, dtype=dtype)


S = renderers.RasterSettings(image_size=8)


@pytest.mark.parametrize(
    "make, exc, words",
    [
        (lambda: (torch.rand(2, 3, 3), torch.rand(1, 2, 4, 3)), ValueError, ["face_vertices", "(B, F, 3, 3)", "rank"]),
        (lambda: (torch.rand(1, 2, 3, 2), torch.rand(1, 2, 4, 3)), ValueError, ["face_vertices", "dimension 3"]),
        (lambda: (torch.ones(1, 2, 3, 3, dtype=torch.int32), torch.rand(1, 2, 4, 3)), TypeError, ["face_vertices", "dtype"]),
        (lambda: (_ok()[0], torch.rand(1, 2, 4, 3, dtype=torch.float64)), TypeError, ["textures", "float64"]),
        (lambda: (_ok()[0], torch.rand(1, 2, 5, 3)), ValueError, ["textures", "not a square"]),
        (lambda: (_ok()[0], torch.rand(1, 3, 4, 3)), ValueError, ["textures", "F=2"]),
        (lambda: (_ok()[0], torch.rand(2, 2, 4, 3)), ValueError, ["textures", "B=1"]),
        (lambda: (_ok()[0], torch.rand(1, 2, 4, 4)), ValueError, ["textures", "dimension 3"]),
        (lambda: (torch.rand(1, 0, 3, 3), torch.rand(1, 0, 4, 3)), ValueError, ["face_vertices", "empty"]),
        (lambda: (torch.rand(0, 2, 3, 3), torch.rand(0, 2, 4, 3)), ValueError, ["face_vertices", "empty"]),
        (lambda: (_ok()[0].index_fill(1, torch.tensor([1]), float("nan")), _ok()[1]), ValueError, ["face_vertices", "NaN"]),
        (lambda: (_ok()[0], _ok()[1].index_fill(1, torch.tensor([0]), float("inf"))), ValueError, ["textures", "Inf"]),
        (lambda: (_ok()[0], torch.rand(1, 2, 4, 3, device="meta")), ValueError, ["different devices"]),
        (lambda: ([[0.0]], _ok()[1]), TypeError, ["face_vertices", "torch.Tensor"]),
    ],
)  # fmt: skip
def test_bad_inputs(backend, make, exc, words):
    fv, tex = make()
    with pytest.raises(exc) as info:
        renderers.rasterize(fv, tex, S, renderer=backend)
    for w in words:
        assert w in str(info.value), str(info.value)


def test_vertex_texture_shape(backend):
    fv, _ = _ok()
    with pytest.raises(ValueError, match=r"texture_type='vertex'.*\(B, F, 3, 3\)"):
        renderers.rasterize(fv, torch.rand(1, 2, 4, 3), S.replace(texture_type="vertex"), renderer=backend)


def test_memory_budget(backend):
    fv, tex = _ok()
    with pytest.raises(ValueError, match="max_memory_mb"):
        renderers.rasterize(fv.expand(64, 2, 3, 3), tex.expand(64, 2, 4, 3), S.replace(image_size=4096),
                            renderer=backend)  # fmt: skip


def test_zbuffer_validates_too(backend):
    with pytest.raises(ValueError, match="face_vertices"):
        renderers.zbuffer(torch.rand(1, 2, 3), S, renderer=backend)


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(sigma=-1.0), ["sigma", "-1.0"]),
        (dict(gamma=0), ["gamma"]),
        (dict(dist_mode="l2"), ["dist_mode", "'l2'", "euclidean"]),
        (dict(alpha_mode="max"), ["alpha_mode", "prod"]),
        (dict(rgb_mode="soft"), ["rgb_mode", "softmax"]),
        (dict(texture_type="uv"), ["texture_type", "surface"]),
        (dict(image_size=(0, 8)), ["image_size"]),
        (dict(image_size=(8, 8, 8)), ["image_size"]),
        (dict(near=10.0, far=5.0), ["far", "near"]),
        (dict(dist_eps=0.7), ["dist_eps"]),
        (dict(background=(0.0, 2.0, 0.0)), ["background"]),
        (dict(double_sided="yes"), ["double_sided"]),
    ],
)
def test_settings_validation(kw, words):
    with pytest.raises(ValueError) as info:
        renderers.RasterSettings(**kw)
    for w in words:
        assert w in str(info.value), str(info.value)


def test_unknown_backend_lists_available():
    with pytest.raises(renderers.BackendUnavailableError, match="available.*torch"):
        renderers.get("opengl")
