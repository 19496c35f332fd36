"""``vmr gradcheck``: the same random inputs through several backends, compared pairwise and with
finite differences."""

from __future__ import annotations

import itertools
import math

import torch

import renderers

MODES = {
    "softmax-prod-surface": dict(),
    "softmax-prod-vertex": dict(texture_type="vertex"),
    "hard-rgb": dict(rgb_mode="hard"),
    "barycentric-sum": dict(dist_mode="barycentric", alpha_mode="sum"),
    "hard-dist": dict(dist_mode="hard", alpha_mode="prod"),
    "double-sided": dict(double_sided=True),
}

TOLERANCE = {torch.float64: dict(fwd=1e-9, grad=1e-7, fd=1e-4), torch.float32: dict(fwd=2e-4, grad=2e-3, fd=5e-2)}


def scene(mesh: str | None, dtype: torch.dtype, seed: int, batch: int = 2):
    """face_vertices (B, F, 3, 3) of a mesh file seen by random weak-perspective cameras, or a random soup."""
    g = torch.Generator().manual_seed(seed)
    if mesh is None:
        fv = (torch.rand(batch, 8, 3, 3, generator=g, dtype=dtype) * 2 - 1) * 0.8
        fv[..., 2] = 1.5 + 3 * torch.rand(batch, 8, 3, generator=g, dtype=dtype)
        return fv
    from .fit import load_target

    v, f, _ = load_target(mesh)
    v, f = torch.as_tensor(v, dtype=dtype), torch.as_tensor(f)
    q = torch.nn.functional.normalize(torch.randn(batch, 4, generator=g, dtype=dtype), dim=-1)
    p = renderers.cameras.weak_perspective(v.expand(batch, -1, -1), torch.full((batch,), 0.8, dtype=dtype),
                                           torch.zeros(batch, 2, dtype=dtype), q, z_offset=3.0)  # fmt: skip
    return renderers.face_vertices(p, f)


def _run(name, fv, tex, settings, upstream):
    a = fv.clone().requires_grad_(True)
    t = tex.clone().requires_grad_(True)
    out = renderers.rasterize(a, t, settings, renderer=name)
    (out * upstream).sum().backward()
    z = torch.zeros_like
    return out.detach(), (a.grad if a.grad is not None else z(a)), (t.grad if t.grad is not None else z(t))


def _fd_error(name, fv, tex, settings, upstream, grads, seed):
    """Relative error of grad . u against a central difference along a random direction u."""
    g = torch.Generator().manual_seed(seed)
    u_v = torch.randn(fv.shape, generator=g, dtype=fv.dtype)
    u_t = torch.randn(tex.shape, generator=g, dtype=tex.dtype)
    eps = 1e-6 if fv.dtype == torch.float64 else 1e-3
    with torch.no_grad():
        plus = (renderers.rasterize(fv + eps * u_v, tex + eps * u_t, settings, renderer=name) * upstream).sum()
        minus = (renderers.rasterize(fv - eps * u_v, tex - eps * u_t, settings, renderer=name) * upstream).sum()
    numeric = float((plus - minus) / (2 * eps))
    analytic = float((grads[0] * u_v).sum() + (grads[1] * u_t).sum())
    return abs(numeric - analytic) / max(1.0, abs(numeric))


def run(backends: list[str], mesh: str | None, dtype: torch.dtype, image_size: int, seed: int,
        modes: list[str] | None = None) -> tuple[list[dict], bool]:  # fmt: skip
    """Returns (rows, ok): one row per mode and backend pair (and per backend vs finite differences)."""
    rows, ok = [], True
    tol = TOLERANCE[dtype]
    for mode_name in modes or list(MODES):
        mode = MODES[mode_name]
        settings = renderers.RasterSettings(image_size=image_size, sigma=2e-3, gamma=2e-2, **mode)
        fv = scene(mesh, dtype, seed)
        g = torch.Generator().manual_seed(seed + 1)
        t = 9 if settings.texture_type == "surface" else 3
        tex = torch.rand(fv.shape[0], fv.shape[1], t, 3, generator=g, dtype=dtype)
        upstream = torch.randn(fv.shape[0], 4, settings.height, settings.width, generator=g, dtype=dtype)
        res = {b: _run(b, fv, tex, settings, upstream) for b in backends}
        for b in backends:
            err = _fd_error(b, fv, tex, settings, upstream, res[b][1:], seed + 2)
            good = err <= tol["fd"]
            ok &= good
            rows.append(dict(mode=mode_name, pair=f"{b} vs finite diff", fwd_abs=math.nan, grad_abs=math.nan,
                             grad_rel=err, ok=good))  # fmt: skip
        for a, b in itertools.combinations(backends, 2):
            fwd = float((res[a][0] - res[b][0]).abs().max())
            gabs = max(float((res[a][i] - res[b][i]).abs().max()) for i in (1, 2))
            gscale = max(float(res[b][i].abs().max()) for i in (1, 2))
            grel = gabs / max(gscale, 1e-30)
            good = fwd <= tol["fwd"] and grel <= tol["grad"]
            ok &= good
            rows.append(dict(mode=mode_name, pair=f"{a} vs {b}", fwd_abs=fwd, grad_abs=gabs, grad_rel=grel, ok=good))
    return rows, ok


def format_table(rows: list[dict]) -> str:
    head = f"{'mode':<22} {'pair':<26} {'fwd max abs':>12} {'grad max abs':>13} {'grad rel':>10}  result"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['mode']:<22} {r['pair']:<26} {r['fwd_abs']:>12.3e} {r['grad_abs']:>13.3e} "
                     f"{r['grad_rel']:>10.3e}  {'ok' if r['ok'] else 'DISAGREE'}")  # fmt: skip
    return "\n".join(lines)
