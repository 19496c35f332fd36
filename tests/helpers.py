"""Shared test helpers: small scenes, tolerances per dtype, a float64 gradient check."""

from __future__ import annotations

import math
import os

import torch

import renderers

# Device the conformance suite computes on: inputs are built on the CPU and moved there, results
# come back, so the same tests check CUDA (VMR_TEST_DEVICE=cuda, see scripts/device/gpu.sh).
DEVICE = torch.device(os.environ.get("VMR_TEST_DEVICE", "cpu"))


def rasterize(fv, tex, settings=None, renderer="torch", **kw):
    """renderers.rasterize on DEVICE; differentiable w.r.t. the CPU inputs; result on the CPU."""
    return renderers.rasterize(fv.to(DEVICE), tex.to(DEVICE), settings, renderer=renderer, **kw).cpu()


def zbuffer(fv, settings=None, renderer="torch", **kw):
    depth, index = renderers.zbuffer(fv.to(DEVICE), settings, renderer=renderer, **kw)
    return depth.cpu(), index.cpu()


# Tolerances of cross-backend agreement: (forward abs, gradient relative to the gradient's max).
# float32 at gamma = 1e-2 reaches ~1e-6 (spec precision note); we allow some headroom.
TOLERANCES = {torch.float64: (1e-9, 1e-7), torch.float32: (2e-4, 2e-3)}


def random_soup(b=2, f=6, dtype=torch.float64, seed=0, depth=(1.5, 4.5), span=0.9):
    """Random triangle soup (B, F, 3, 3) with corners in [-span, span]^2 and depths in ``depth``."""
    g = torch.Generator().manual_seed(seed)
    fv = (torch.rand(b, f, 3, 3, generator=g, dtype=dtype) * 2 - 1) * span
    fv[..., 2] = depth[0] + torch.rand(b, f, 3, generator=g, dtype=dtype) * (depth[1] - depth[0])
    return fv


def random_textures(fv, settings, seed=1, r=3):
    g = torch.Generator().manual_seed(seed)
    b, f = fv.shape[:2]
    t = r * r if settings.texture_type == "surface" else 3
    return torch.rand(b, f, t, 3, generator=g, dtype=fv.dtype)


def rgba_and_grads(renderer, fv, tex, settings, upstream):
    """Forward and gradients (zeros where autograd gives None) for one backend."""
    a = fv.detach().clone().requires_grad_(True)
    t = tex.detach().clone().requires_grad_(True)
    out = rasterize(a, t, settings, renderer=renderer)
    (out * upstream).sum().backward()
    ga = a.grad if a.grad is not None else torch.zeros_like(a)
    gt = t.grad if t.grad is not None else torch.zeros_like(t)
    return out.detach(), ga, gt


def pixel_centre(r, c, settings):
    s = settings.scale
    return (2 * c + 1 - settings.width) / s, (settings.height - 1 - 2 * r) / s


def sigmoid(x):
    return 1 / (1 + math.exp(-x))
