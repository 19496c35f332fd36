"""Silhouette benchmark: the alpha-only path (``channels="alpha"``) against the full RGBA path, per backend.

``python -m vmr_bench.bm_silhouette [--sizes 64,128] [--repeats 5] [--backends torch,warp,drjit]``

On the sphere cases of :mod:`vmr_bench.cases` (1,280 faces, batch 8, sigma = 1e-4), each timed run
is a forward and backward of ``((alpha - target) ** 2).sum()`` w.r.t. face_vertices, by three routes:

- ``alpha``: ``rasterize(fv, None, settings.replace(channels="alpha"))[:, 0]`` (what
  ``MeshRenderer.silhouette`` does);
- ``rgba_vertex``: channel 3 of the full path with zero vertex textures and softmax RGB (what
  ``MeshRenderer.silhouette`` did before the alpha-only path: the cheapest full path);
- ``rgba_surface``: channel 3 of the full path with the case's R = 6 surface textures.

Runs are interleaved across backends and routes (one round = one run of each, order rotating), after
one untimed warm-up each; the medians are printed as a table and, with ``--json``, written out.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

import torch

import renderers

from . import cases as C
from .timing import apply_run_options, now, sync

ROUTES = ("alpha", "rgba_vertex", "rgba_surface")


def _inputs(case: C.Case, route: str):
    """(settings, textures or None) of one route on a case."""
    s = case.settings
    if route == "alpha":
        return s.replace(channels="alpha"), None
    if route == "rgba_vertex":
        return s.replace(texture_type="vertex"), case.face_vertices.new_zeros(case.face_vertices.shape)
    return s, case.textures


def one_run(name: str, case: C.Case, route: str, target: torch.Tensor) -> float:
    """Seconds of one forward + backward of the silhouette loss by ``route`` on backend ``name``."""
    settings, tex = _inputs(case, route)
    fv = case.face_vertices.detach().clone().requires_grad_(True)
    dev = fv.device
    sync(dev)
    t0 = now()
    out = renderers.rasterize(fv, tex, settings, renderer=name)
    alpha = out[:, 0] if route == "alpha" else out[:, 3]
    ((alpha - target) ** 2).sum().backward()
    sync(dev)
    return now() - t0


def bench(sizes, backends, repeats: int, device: str = "cpu") -> list[dict]:
    rows = []
    for size in sizes:
        spec = C.CaseSpec(f"sphere1280-b8-{size}", ("standard",), "icosphere", 3, 8, size)
        case = C.build(spec, device=device)
        target = case.target[:, 3]
        keys = [(n, r) for n in backends for r in ROUTES]
        for key in keys:  # warm-up: compilation, caches, frozen recordings
            one_run(*key[:1], case, key[1], target)
            one_run(*key[:1], case, key[1], target)
        times = {k: [] for k in keys}
        for i in range(repeats):
            k = i % len(keys)
            for key in keys[k:] + keys[:k]:
                times[key].append(one_run(key[0], case, key[1], target))
        for name in backends:
            med = {r: statistics.median(times[(name, r)]) for r in ROUTES}
            rows.append({"case": spec.name, "backend": name, **{f"{r}_ms": med[r] * 1e3 for r in ROUTES},
                         "speedup_vs_rgba_vertex": med["rgba_vertex"] / med["alpha"],
                         "speedup_vs_rgba_surface": med["rgba_surface"] / med["alpha"], "repeats": repeats})  # fmt: skip
    return rows


def table(rows: list[dict]) -> str:
    head = "| case | backend | alpha-only ms | full (vertex zeros) ms | full (surface R=6) ms | speed-up vs vertex | vs surface |"
    lines = [head, "|" + "---|" * 7]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['backend']} | {r['alpha_ms']:.1f} | {r['rgba_vertex_ms']:.1f} | "
            f"{r['rgba_surface_ms']:.1f} | {r['speedup_vs_rgba_vertex']:.2f}x | {r['speedup_vs_rgba_surface']:.2f}x |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m vmr_bench.bm_silhouette", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="64,128", help="image sizes, comma separated (default 64,128)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per backend and route (default 5)")
    p.add_argument("--backends", default=None, help="comma list (default: every available one)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads of every backend (torch.set_num_threads, VMR_WARP_THREADS, drjit's pool)")
    a = p.parse_args(argv)
    apply_run_options(p, a)
    try:
        sizes = [int(s) for s in a.sizes.split(",") if s.strip()]
    except ValueError:
        p.error(f"--sizes={a.sizes!r}: expected comma-separated integers")
    avail = [n for n, s in renderers.available().items() if s == "available"]
    backends = a.backends.split(",") if a.backends else [n for n in avail if a.device.split(":")[0] in renderers.get(n).devices]
    for n in backends:
        if n not in avail:
            p.error(f"--backends: {n!r} is not available; available: {avail}")
    rows = bench(sizes, backends, a.repeats, a.device)
    print(table(rows))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
