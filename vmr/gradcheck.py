"""``vmr gradcheck``: the same random inputs through several backends, compared pairwise and with
finite differences.

The finite-difference rows check what ``shared/spec/soft-rasterizer.md`` differentiates: the
function with its discrete choices (texel, culling box, inside tests, facing, hard winner) held
fixed. A difference quotient across one of those choices is not such a derivative, so each row
takes it only where the scene makes it one:

- positions: surface textures are made constant per face, so no texel choice changes a value;
  output elements whose z-buffer winner differs at +h and -h (hard RGB) are dropped, and so is
  every element whose central differences at steps h and h/2 disagree (a jump or a kink within
  [-h, h]: culling box, skip threshold, facing flip, clipping of w, a winner change the
  z-buffer does not see). The backend's gradient is then taken for the upstream gradient with
  those elements zeroed, so both sides cover the same elements. (A kink exactly at the
  unperturbed point gives both differences the mean slope and is not seen: a measure-zero case.)
- textures: positions are fixed; no discrete choice depends on the textures and the output is
  affine in them, so nothing is dropped.

A backend's gradient that is wrong still fails: what is dropped depends only on forward values.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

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

# fd rows (quotients in float64 for both dtypes, see fd_dtype): on the soup, the icosphere and the cow the position
# rows reach 1.2e-7 for float64 gradients and 1.9e-5 for float32 ones, the texture rows (exact up to rounding)
# 1.3e-9 and 5.6e-6; a gradient scaled by 1.01 gives ~1e-2.
TOLERANCE = {
    torch.float64: dict(fwd=1e-9, grad=1e-7, positions=1e-5, textures=1e-6),
    torch.float32: dict(fwd=2e-4, grad=2e-3, positions=1e-3, textures=1e-4),
}


@dataclass(frozen=True)
class FiniteDifference:
    """How the finite-difference rows are taken.

    step: h; the quotient is the Richardson combination of the central differences at h and h/2.
    smooth_atol, smooth_rtol: an output element is smooth along u when its two central
        differences d_h, d_h/2 satisfy |d_h - d_h/2| <= smooth_atol + smooth_rtol * |d_h/2|.
        A jump J within [-h, h] makes them differ by J / (2h); one that passes moves the
        quotient by at most 7/3 of that bound.
    position_directions, texture_directions: random directions u (entries N(0, 1)) per row.
    """

    step: float
    smooth_atol: float
    smooth_rtol: float
    position_directions: int = 1
    texture_directions: int = 1


FD = {
    torch.float64: FiniteDifference(step=1e-6, smooth_atol=1e-8, smooth_rtol=1e-6),
    torch.float32: FiniteDifference(step=1e-3, smooth_atol=1e-3, smooth_rtol=1e-2),
}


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


def constant_per_face(textures: torch.Tensor, settings: renderers.RasterSettings) -> torch.Tensor:
    """Surface textures (B, F, T, 3) -> the same shape with every texel of a face set to the face's mean,
    so the texel choice changes no value. Concretely, out[b, f, t] = textures[b, f].mean(0). Vertex
    textures (B, F, 3, 3) are returned as they are (their colour is smooth in position)."""
    if settings.texture_type != "surface":
        return textures
    return textures.mean(dim=2, keepdim=True).expand_as(textures).contiguous()


def _name(renderer) -> str:
    return renderer if isinstance(renderer, str) else renderer.name


def _forward_many(renderer, settings, inputs: list[tuple[torch.Tensor, torch.Tensor]]) -> list[torch.Tensor]:
    """rgba (B, 4, H, W) of each (face_vertices (B, F, 3, 3), textures) pair, no graph. One call each:
    stacking them on the batch axis costs the torch backend more than separate calls (on the cow at 24 x 24,
    batch 16 took 3x the time of 8 calls of batch 2)."""
    with torch.no_grad():
        return [renderers.rasterize(f, t, settings, renderer=renderer) for f, t in inputs]


class Graph:
    """One forward with its autograd graph kept, so that several upstream gradients can be pulled back.

    out: rgba (B, 4, H, W) of face_vertices fv (B, F, 3, 3) and textures tex.
    """

    def __init__(self, renderer, fv: torch.Tensor, tex: torch.Tensor, settings: renderers.RasterSettings):
        self.fv, self.tex = fv.detach().clone().requires_grad_(True), tex.detach().clone().requires_grad_(True)
        self.out = renderers.rasterize(self.fv, self.tex, settings, renderer=renderer)
        self._last = (None, None)  # (upstream, its grads): the same upstream tensor is pulled back once

    def grads(self, upstream: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """upstream (B, 4, H, W) -> d<rgba, upstream>/d fv (B, F, 3, 3) and d/d tex (shape of tex)."""
        if self._last[0] is not upstream:
            g = torch.autograd.grad(self.out, (self.fv, self.tex), upstream, retain_graph=True, allow_unused=True)
            self._last = (upstream, tuple(torch.zeros_like(x) if d is None else d for d, x in zip(g, (self.fv, self.tex))))
        return self._last[1]


def central_differences(f, x: torch.Tensor, u: torch.Tensor, h: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Element-wise central differences along u at steps h and h/2; f maps a list of inputs (shape of x)
    to the list of their outputs (any one shape).

    Concretely, d_h = (f(x + h u) - f(x - h u)) / (2h) and d_h2 = (f(x + h/2 u) - f(x - h/2 u)) / h.
    """
    plus, minus, plus2, minus2 = f([x + h * u, x - h * u, x + 0.5 * h * u, x - 0.5 * h * u])
    return (plus - minus) / (2 * h), (plus2 - minus2) / h


def richardson(d_h: torch.Tensor, d_h2: torch.Tensor) -> torch.Tensor:
    """The O(h^4) derivative from central differences at h and h/2 (same shape): (4 d_h2 - d_h) / 3."""
    return (4 * d_h2 - d_h) / 3


def smooth(d_h: torch.Tensor, d_h2: torch.Tensor, fd: FiniteDifference) -> torch.Tensor:
    """bool, shape of d_h: True where the two central differences agree (no jump or kink within [-h, h])."""
    return (d_h - d_h2).abs() <= fd.smooth_atol + fd.smooth_rtol * d_h2.abs()


def winner_unchanged(renderer, fv, u, h, settings) -> torch.Tensor:
    """bool (B, 4, H, W): False on the RGB channels of pixels whose hard z-buffer face differs at
    fv + h u and fv - h u (B, F, 3, 3); alpha does not depend on the winner."""
    _, plus = renderers.zbuffer(fv + h * u, settings, renderer=renderer)
    _, minus = renderers.zbuffer(fv - h * u, settings, renderer=renderer)
    same = (plus == minus).unsqueeze(1)
    return torch.cat((same.expand(-1, 3, -1, -1), torch.ones_like(same)), dim=1)


@dataclass
class DirectionResult:
    """One direction u: the quotient and the backend's grad . u over the same elements, and the counts."""

    numeric: float
    analytic: float
    scale: float  # max(|grad|_2, |numeric|): |grad|_2 is the typical |grad . u| for u of N(0, 1) entries
    outputs: int
    nonzero: int
    dropped: dict

    @property
    def rel(self) -> float:
        return abs(self.numeric - self.analytic) / self.scale if self.scale > 0 else 0.0


def fd_dtype(renderer, dtype: torch.dtype) -> torch.dtype:
    """The dtype the difference quotients are taken in: float64 wherever the backend computes it (a
    float32 gradient is checked against float64 differences of the same function), else ``dtype``."""
    return torch.float64 if renderers.get(renderer).supports_float64 else dtype


def _result(numeric_elems, upstream, grad, u, outputs, dropped) -> DirectionResult:
    """numeric_elems (B, 4, H, W) the quotient per output element, upstream (B, 4, H, W) with dropped
    elements zeroed, grad the backend's gradient for that upstream (shape of u); sums in float64."""
    numeric = float((upstream.double() * numeric_elems.double()).sum())
    return DirectionResult(numeric=numeric, analytic=float((grad.double() * u.double()).sum()),
                           scale=max(float(grad.double().norm()), abs(numeric)), outputs=outputs,
                           nonzero=int(((numeric_elems != 0) & (upstream != 0)).sum()), dropped=dropped)  # fmt: skip


def position_direction(renderer, graph: Graph, settings, upstream, u) -> DirectionResult:
    """Finite differences of <rgba, upstream> along u (B, F, 3, 3) in graph's face_vertices, its textures
    fixed; elements across a discrete choice are dropped from both sides."""
    dt = fd_dtype(renderer, graph.fv.dtype)
    fd, fv, tex, u_fd = FD[dt], graph.fv.detach().to(dt), graph.tex.detach().to(dt), u.to(dt)
    d_h, d_h2 = central_differences(lambda xs: _forward_many(renderer, settings, [(x, tex) for x in xs]),
                                    fv, u_fd, fd.step)  # fmt: skip
    keep = torch.ones_like(d_h, dtype=torch.bool)
    dropped = {}
    if settings.rgb_mode == "hard":
        same = winner_unchanged(renderer, fv, u_fd, fd.step, settings)
        dropped["winner changed"] = int((~same).sum())
        keep &= same
    ok = smooth(d_h, d_h2, fd)
    dropped["not smooth"] = int((keep & ~ok).sum())
    keep &= ok
    masked = upstream if bool(keep.all()) else upstream * keep
    return _result(richardson(d_h, d_h2), masked, graph.grads(masked)[0], u, d_h.numel(), dropped)


def texture_direction(renderer, graph: Graph, settings, upstream, u) -> DirectionResult:
    """Finite differences of <rgba, upstream> along u (shape of the textures), positions fixed. No discrete
    choice depends on the textures and the output is affine in them: nothing drops, the central
    difference at h is exact up to rounding."""
    dt = fd_dtype(renderer, graph.fv.dtype)
    fv, tex, u_fd, h = graph.fv.detach().to(dt), graph.tex.detach().to(dt), u.to(dt), FD[dt].step
    plus, minus = _forward_many(renderer, settings, [(fv, tex + h * u_fd), (fv, tex - h * u_fd)])
    return _result((plus - minus) / (2 * h), upstream, graph.grads(upstream)[1], u, plus.numel(), {})


def _fd_row(mode_name, name, wrt, results: list[DirectionResult], tol) -> dict:
    """One table row from the directions of one (mode, backend, wrt)."""
    err = max(r.rel for r in results)
    dropped = {}
    for r in results:
        for why, n in r.dropped.items():
            dropped[why] = dropped.get(why, 0) + n
    outputs = sum(r.outputs for r in results)
    return dict(mode=mode_name, pair=f"{name} vs fd ({wrt})", fwd_abs=None, grad_abs=None, grad_rel=err,
                ok=err <= tol, tol=tol, directions=len(results), outputs=outputs,
                compared=outputs - sum(dropped.values()), nonzero=sum(r.nonzero for r in results),
                dropped=dropped)  # fmt: skip


def _pair_row(mode_name, a, b, res_a, res_b, tol) -> dict:
    fwd = float((res_a[0] - res_b[0]).abs().max())
    gabs = max(float((res_a[i] - res_b[i]).abs().max()) for i in (1, 2))
    gscale = max(float(res_b[i].abs().max()) for i in (1, 2))
    grel = gabs / max(gscale, 1e-30)
    return dict(mode=mode_name, pair=f"{a} vs {b}", fwd_abs=fwd, grad_abs=gabs, grad_rel=grel,
                ok=fwd <= tol["fwd"] and grel <= tol["grad"], outputs=res_a[0].numel(),
                gradients=res_a[1].numel() + res_a[2].numel())  # fmt: skip


def run(backends: list, mesh: str | None, dtype: torch.dtype, image_size: int, seed: int,
        modes: list[str] | None = None) -> tuple[list[dict], bool]:  # fmt: skip
    """Returns (rows, ok): per mode, two rows per backend against finite differences (positions,
    textures) and one row per backend pair. ``backends`` holds names or Renderer instances.

    Every row has mode, pair, fwd_abs, grad_abs (None on fd rows), grad_rel, ok and outputs; fd rows add
    tol, directions, compared, nonzero (compared elements whose quotient is nonzero) and dropped
    ({reason: count}); pair rows add gradients (entries compared)."""
    if dtype not in TOLERANCE:
        raise ValueError(f"dtype: expected one of {list(TOLERANCE)}, got {dtype}")
    unknown = [m for m in modes or () if m not in MODES]
    if unknown:
        raise ValueError(f"modes: unknown {unknown}; known: {list(MODES)}")
    rows = []
    tol, fd = TOLERANCE[dtype], FD[dtype]  # fd: only the direction counts here
    for mode_name in modes or list(MODES):
        settings = renderers.RasterSettings(image_size=image_size, sigma=2e-3, gamma=2e-2, **MODES[mode_name])
        fv = scene(mesh, dtype, seed)
        g = torch.Generator().manual_seed(seed + 1)
        t = 9 if settings.texture_type == "surface" else 3
        tex = torch.rand(fv.shape[0], fv.shape[1], t, 3, generator=g, dtype=dtype)
        flat = constant_per_face(tex, settings)
        upstream = torch.randn(fv.shape[0], 4, settings.height, settings.width, generator=g, dtype=dtype)
        u_pos = [torch.randn(fv.shape, generator=g, dtype=dtype) for _ in range(fd.position_directions)]
        u_tex = [torch.randn(tex.shape, generator=g, dtype=dtype) for _ in range(fd.texture_directions)]
        res = {}
        for b in backends:
            name = _name(b)
            base = Graph(b, fv, tex, settings)
            res[name] = (base.out.detach(), *base.grads(upstream))
            flat_graph = base if flat is tex else Graph(b, fv, flat, settings)
            pos = [position_direction(b, flat_graph, settings, upstream, u) for u in u_pos]
            rows.append(_fd_row(mode_name, name, "positions", pos, tol["positions"]))
            txt = [texture_direction(b, base, settings, upstream, u) for u in u_tex]
            rows.append(_fd_row(mode_name, name, "textures", txt, tol["textures"]))
        for a, b in itertools.combinations(list(res), 2):
            rows.append(_pair_row(mode_name, a, b, res[a], res[b], tol))
    return rows, all(r["ok"] for r in rows)


def _checked(r: dict) -> str:
    """What a row compared, in words."""
    if "directions" not in r:
        return f"{r['outputs']} outputs, {r['gradients']} gradient entries"
    drops = ", ".join(f"{n} {why}" for why, n in r["dropped"].items()) or "none"  # every test that ran, 0s too
    return (f"{r['directions']} dir x {r['outputs'] // r['directions']} outputs: {r['compared']} compared "
            f"({r['nonzero']} nonzero), dropped: {drops}")  # fmt: skip


def _num(x, width: int) -> str:
    return f"{'-':>{width}}" if x is None else f"{x:>{width}.3e}"


NOTES = """\
fd rows: <rgba, random upstream> differentiated along random directions u (entries N(0, 1)); grad rel =
  |fd - grad . u| / max(|grad|_2, |fd|), worst direction; fd = Richardson of central differences at h, h/2,
  taken in float64 whatever --dtype (the gradient under test is that of --dtype).
  positions: surface textures constant per face (no texel choice changes a value); dropped where the
  z-buffer winner differs at +h and -h (hard rgb), or where the differences at h and h/2 disagree (not
  smooth: culling box, facing flip, clipping kink); the gradient is taken with those elements' upstream zeroed.
  textures: positions fixed, nothing dropped (no discrete choice depends on them; the output is affine in them)."""


def format_table(rows: list[dict]) -> str:
    head = (f"{'mode':<22} {'pair':<26} {'fwd max abs':>12} {'grad max abs':>13} {'grad rel':>10}  "
            f"{'result':<8}  checked")  # fmt: skip
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['mode']:<22} {r['pair']:<26} {_num(r['fwd_abs'], 12)} {_num(r['grad_abs'], 13)} "
                     f"{_num(r['grad_rel'], 10)}  {'ok' if r['ok'] else 'DISAGREE':<8}  {_checked(r)}")  # fmt: skip
    return "\n".join(lines + [NOTES])
