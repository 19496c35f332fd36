"""Rasterizer benchmark: forward, backward and both, every available backend, same inputs, one process.

Per case (see :mod:`vmr_bench.cases`):

1. count the relevant pixel-face pairs (the work the spec's culling leaves);
2. first call of every backend, timed apart (compilation, caches), which also gives its output
   and gradients; every backend is compared with the torch backend (forward and gradients); a
   backend that disagrees is reported as failing and not timed;
3. warm-up run(s), excluded; then ``repeats`` timed runs, interleaved across backends (the order
   rotates every round) so that machine drift hits all of them alike. Each run times the forward
   (rasterize + loss), the backward (``loss.backward()``) and the two together; peak memory is
   sampled during every timed run. On the CPU every timed run starts after a pause of
   ``settle_s`` (50 ms), so that no backend pays for the worker threads the previous one left
   spinning (measured on the 2-core CPU, sphere1280-b8-128: warp right after drjit 54.5 ms, after
   drjit and 50 ms 43.5, after warp and 50 ms 43.5; drjit after warp 23.4 / 23.1);
4. the naive dense formulation (``renderers.backends.torch.dense``): on a random subset of pixels,
   scaled up to the whole image (an estimate, labelled so), and in full on the target cases when
   the estimate says it fits ``dense_full_budget_s``.

The loss is ``((rgba - target) ** 2).sum()`` for the case's fixed random target, so it runs through
both the silhouette (alpha) and the textured RGB.
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

import renderers
from renderers.backends.torch.dense import dense_rasterize

from . import cases as C
from .timing import PeakMemory, now, release_free_memory, summarize, sync

# Cross-backend float32 tolerances (spec "Precision": at gamma = 1e-4 a correct float32 result
# differs from float64 by up to ~3e-4 on a few percent of pixels, and texel choices differ on a
# measure-zero set of pixels, hence a percentile bound plus a loose max).
FWD_P995_TOL = 1e-3  # 99.5th percentile of |rgba - rgba_torch|
FWD_MAX_TOL = 5e-2  # max |rgba - rgba_torch|
GRAD_REL_TOL = 1e-2  # ||g - g_torch|| / ||g_torch|| of each flattened gradient


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@dataclass
class BenchConfig:
    """Knobs of one benchmark run (the command line fills it)."""

    backends: list[str]
    device: str = "cpu"
    repeats: int = 5
    min_repeats: int = 3  # fewer only when a single run alone exceeds the case budget
    warmup: int = 1
    case_budget_s: float = 20.0  # timed seconds per case and backend that set the repeat count
    dense: bool = True
    dense_full_cases: tuple[str, ...] = C.TARGET_CASES
    dense_full_budget_s: float = 300.0  # run the dense baseline in full only if its estimate fits
    dense_subset_elements: int = 2_000_000  # B * P * F of the dense pixel subset
    dense_repeats: int = 3
    check: bool = True
    settle_s: float = 0.05  # CPU: idle time before each timed run (see the module docstring)
    extra: dict = field(default_factory=dict)


@dataclass
class RunResult:
    fwd: float
    bwd: float
    total: float
    peak_bytes: int = 0
    maxrss_delta_bytes: int = 0
    rss_abs_peak_bytes: int = 0


def one_run(name: str, case: C.Case, fv: torch.Tensor, tex: torch.Tensor, keep: bool = False,
            memory: bool = True):  # fmt: skip
    """One timed forward + backward of backend ``name``. Returns (RunResult, (rgba, g_fv, g_tex) or None)."""
    fv.grad = None
    tex.grad = None
    dev = case.face_vertices.device
    mem = PeakMemory(dev) if memory else None
    if mem:
        release_free_memory()
        mem.__enter__()
    try:
        sync(dev)
        t0 = now()
        rgba = renderers.rasterize(fv, tex, case.settings, renderer=name)
        loss = ((rgba - case.target) ** 2).sum()
        sync(dev)
        t1 = now()
        loss.backward()
        sync(dev)
        t2 = now()
    finally:
        if mem:
            mem.__exit__(None, None, None)
    res = RunResult(t1 - t0, t2 - t1, t2 - t0)
    if mem:
        res.peak_bytes, res.maxrss_delta_bytes = mem.peak_bytes, mem.maxrss_delta_bytes
        res.rss_abs_peak_bytes = mem.rss_abs_peak_bytes
    out = (rgba.detach(), fv.grad.detach().clone(), tex.grad.detach().clone()) if keep else None
    fv.grad = None
    tex.grad = None
    return res, out


def compare(ref, got, with_grads: bool = True) -> dict:
    """Forward error statistics and gradient relative errors of ``got`` against ``ref`` (torch)."""
    r_out, g_out = ref[0].double(), got[0].double()
    err = (g_out - r_out).abs().flatten().cpu().numpy()
    res = {
        "fwd_p995_abs_err": float(np.percentile(err, 99.5)),
        "fwd_max_abs_err": float(err.max()),
        "fwd_mean_abs_err": float(err.mean()),
        "fwd_frac_above_2e-3": float((err > 2e-3).mean()),
    }
    ok = res["fwd_p995_abs_err"] < FWD_P995_TOL and res["fwd_max_abs_err"] < FWD_MAX_TOL
    if with_grads:
        for key, i in (("grad_face_vertices_rel_err", 1), ("grad_textures_rel_err", 2)):
            a, b = ref[i].double().flatten(), got[i].double().flatten()
            res[key.replace("_rel_err", "_nonfinite")] = int((~torch.isfinite(b)).sum())
            denom = float(a.norm())
            res[key] = float((b - a).norm()) / denom if denom > 0 else float(b.norm())
            ok = ok and math.isfinite(res[key]) and res[key] < GRAD_REL_TOL
    res["tolerances"] = {"fwd_p995": FWD_P995_TOL, "fwd_max": FWD_MAX_TOL, "grad_rel": GRAD_REL_TOL}
    res["ok"] = bool(ok)
    return res


def backend_threads(name: str, renderer, device: str) -> dict:
    """Threads a backend uses, where known: its own attribute, else what its library reports."""
    info: dict = {"torch_threads": torch.get_num_threads()}
    for attr in ("num_threads", "threads", "thread_count"):
        v = getattr(renderer, attr, None)
        if v is not None:
            try:
                info["backend_threads"] = v() if callable(v) else v
            except Exception as exc:  # reported, not hidden
                info["backend_threads"] = f"error: {exc}"
            break
    if "backend_threads" not in info:
        if name == "torch":
            info["backend_threads"] = torch.get_num_threads()
        elif name == "drjit" and "drjit" in sys.modules:
            try:
                info["backend_threads"] = int(sys.modules["drjit"].thread_count())
            except Exception as exc:
                info["backend_threads"] = f"unknown ({exc})"
        elif name == "warp" and device == "cpu":
            info["backend_threads"] = "threads() workers per launch (the CPU launches are split by the backend)"
        else:
            info["backend_threads"] = None
    return info


def _stats(runs: list[RunResult], pairs: int, batch: int) -> dict:
    out = {k: summarize([getattr(r, k) for r in runs]) for k in ("fwd", "bwd", "total")}
    med = out["total"]["median"]
    out["ns_per_pair"] = {
        k: (out[k]["median"] / pairs * 1e9 if pairs and out[k]["median"] is not None else None)
        for k in ("fwd", "bwd", "total")
    }
    out["ms_per_image"] = med / batch * 1e3 if med is not None else None
    return out


def _repeats_for(t_run: float, cfg: BenchConfig) -> int:
    if t_run <= 0:
        return cfg.repeats
    n = int(cfg.case_budget_s // t_run)
    if n >= cfg.min_repeats:
        return min(cfg.repeats, n)
    return max(1, min(cfg.repeats, cfg.min_repeats if t_run * cfg.min_repeats <= 2 * cfg.case_budget_s else n))


def bench_case(case: C.Case, cfg: BenchConfig) -> dict:
    """Benchmark every backend of ``cfg`` on one case; returns the case's JSON record."""
    t_start = now()
    pairs = C.relevant_pairs(case)
    rec = {
        **case.describe(),
        "relevant_pairs": pairs,
        "relevant_pairs_per_image": pairs / case.batch,
        "dense_elements": C.dense_elements(case),
        "sqrt_threshold_pixels": C.sqrt_threshold_pixels(case),
        "backends": {},
    }
    log(f"[{case.name}] B={case.batch} F={case.faces} S={case.image_size}: {pairs:,} relevant pairs")
    names = list(cfg.backends)
    leaves = {}
    ref = None
    # 1-2. first call (timed apart) and correctness against torch
    order = (["torch"] if "torch" in names else []) + [n for n in names if n != "torch"]
    for name in order:
        entry = rec["backends"][name] = {"status": "ok"}
        try:
            renderer = renderers.get(name, device=case.face_vertices.device)
            fv, tex = case.leaves()
            res, out = one_run(name, case, fv, tex, keep=cfg.check)
            entry["first_call_s"] = res.total
            entry["first_call"] = asdict(res)
            entry["threads"] = backend_threads(name, renderer, case.face_vertices.device.type)
            leaves[name] = (fv, tex)
            if name == "torch":
                ref = out
                entry["check"] = {"ok": True, "reference": True}
            elif cfg.check:
                if ref is None:  # torch not selected: compute the reference anyway, untimed
                    _, ref = one_run("torch", case, *case.leaves(), keep=True, memory=False)
                entry["check"] = compare(ref, out)
                if not entry["check"]["ok"]:
                    entry["status"] = "fail"
                    entry["message"] = "disagrees with the torch backend; not timed"
                    del leaves[name]
            log(f"  {name}: first call {res.total:.3f} s" + (f"  [{entry['status']}]" if entry["status"] != "ok" else ""))
        except Exception as exc:
            entry["status"] = "error"
            entry["message"] = f"{type(exc).__name__}: {exc}"
            entry["traceback"] = traceback.format_exc(limit=6)
            leaves.pop(name, None)
            log(f"  {name}: ERROR {entry['message']}")
    ref_fwd = ref
    # 3. warm-up (excluded), then interleaved timed rounds
    timed_names = [n for n in order if n in leaves]
    n_rep = {}
    for name in timed_names:
        first = rec["backends"][name]["first_call_s"]
        warm = []
        for i in range(max(1, cfg.warmup)):  # the first untimed run also measures peak memory
            try:
                res = one_run(name, case, *leaves[name], memory=(i == 0))[0]
                if i == 0:
                    rec["backends"][name]["peak_mem_bytes"] = res.peak_bytes
                    rec["backends"][name]["rss_abs_peak_bytes"] = res.rss_abs_peak_bytes
                    rec["backends"][name]["maxrss_delta_bytes"] = res.maxrss_delta_bytes
                if i < cfg.warmup:
                    warm.append(res.total)
            except Exception as exc:
                rec["backends"][name].update(status="error", message=f"warm-up: {type(exc).__name__}: {exc}")
                break
            if res.total > cfg.case_budget_s / 2:  # one warm-up is enough for a long run
                break
        rec["backends"][name]["warmup_s"] = warm
        if rec["backends"][name]["status"] == "ok":
            n_rep[name] = _repeats_for(min(warm) if warm else first, cfg)
    runs: dict[str, list[RunResult]] = {n: [] for n in n_rep}
    active = list(n_rep)
    for r in range(max(n_rep.values(), default=0)):
        k = r % len(active) if active else 0
        for name in active[k:] + active[:k]:
            if len(runs[name]) >= n_rep[name] or rec["backends"][name]["status"] != "ok":
                continue
            if case.face_vertices.device.type == "cpu" and cfg.settle_s > 0:
                time.sleep(cfg.settle_s)
            try:
                runs[name].append(one_run(name, case, *leaves[name], memory=False)[0])
            except Exception as exc:
                rec["backends"][name].update(status="error", message=f"timed run: {type(exc).__name__}: {exc}")
    for name, rs in runs.items():
        entry = rec["backends"][name]
        if rs:
            entry.update(_stats(rs, pairs, case.batch))
            entry["repeats"] = len(rs)
            log(
                f"  {name}: fwd {entry['fwd']['median'] * 1e3:.1f} ms  bwd {entry['bwd']['median'] * 1e3:.1f} ms  "
                f"total {entry['total']['median'] * 1e3:.1f} ms (n={len(rs)})  {entry['ns_per_pair']['total']:.0f} ns/pair"
            )
    # 4. dense baseline
    if cfg.dense:
        try:
            rec["dense"] = bench_dense(case, cfg, ref_fwd, pairs)
        except Exception as exc:
            rec["dense"] = {"status": "error", "message": f"{type(exc).__name__}: {exc}",
                            "traceback": traceback.format_exc(limit=6)}  # fmt: skip
            log(f"  dense: ERROR {rec['dense']['message']}")
        d = rec["dense"]
        if d.get("total", {}).get("median"):
            for name in runs:
                e = rec["backends"][name]
                if e.get("total", {}).get("median"):
                    e["speedup_vs_dense"] = d["total"]["median"] / e["total"]["median"]
    rec["wall_s"] = now() - t_start
    return rec


def _dense_subset(case: C.Case, cfg: BenchConfig) -> torch.Tensor:
    per_pixel = case.batch * case.faces
    p = int(min(case.pixels, max(16, cfg.dense_subset_elements // per_pixel)))
    gen = torch.Generator().manual_seed(C.SEED)
    return torch.randperm(case.pixels, generator=gen)[:p].sort().values.to(case.face_vertices.device)


def _dense_run(case: C.Case, fv, tex, idx, keep=False):
    fv.grad = None
    tex.grad = None
    dev = case.face_vertices.device
    release_free_memory()
    with PeakMemory(dev) as mem:
        sync(dev)
        t0 = now()
        if idx is None:
            out = dense_rasterize(fv, tex, case.settings)
            target = case.target
        else:
            out = dense_rasterize(fv, tex, case.settings, pixel_subset=idx)
            target = case.target.flatten(2)[:, :, idx]
        loss = ((out - target) ** 2).sum()
        sync(dev)
        t1 = now()
        loss.backward()
        sync(dev)
        t2 = now()
    res = RunResult(t1 - t0, t2 - t1, t2 - t0, mem.peak_bytes, mem.maxrss_delta_bytes, mem.rss_abs_peak_bytes)
    kept = (out.detach(), fv.grad.detach().clone(), tex.grad.detach().clone()) if keep else None
    return res, kept


def bench_dense(case: C.Case, cfg: BenchConfig, ref, pairs: int) -> dict:
    """Dense baseline: a timed pixel subset scaled to the image (estimate), and in full where it fits."""
    fv, tex = case.leaves()
    idx = _dense_subset(case, cfg)
    scale = case.pixels / idx.numel()
    # The first run gives the output for the check; it is a warm-up when short, else the only sample.
    first, kept = _dense_run(case, fv, tex, idx, keep=True)
    runs = [] if first.total < 2.0 else [first]
    spent = first.total
    while len(runs) < cfg.dense_repeats and (not runs or spent + first.total <= cfg.case_budget_s):
        res, _ = _dense_run(case, fv, tex, idx)
        runs.append(res)
        spent += res.total
    est = {}
    for key in ("fwd", "bwd", "total"):
        s = summarize([getattr(r, key) * scale for r in runs])
        est[key] = s
    d = {
        "status": "ok",
        "mode": "estimate",
        "pixels_timed_per_image": int(idx.numel()),
        "scale": scale,
        **est,
        "subset_peak_mem_bytes": max(r.peak_bytes for r in [first, *runs]),
        "repeats": len(runs),
    }
    if ref is not None and cfg.check:
        sub_ref = ref[0].flatten(2)[:, :, idx]
        d["check"] = compare((sub_ref,), (kept[0],), with_grads=False)
    est_total = est["total"]["median"]
    log(f"  dense estimate ({idx.numel()} of {case.pixels} px/image): total {est_total:.2f} s")
    if case.name in cfg.dense_full_cases:
        if est_total <= cfg.dense_full_budget_s:
            log(f"  dense: full run (estimate {est_total:.0f} s) ...")
            res, kept = _dense_run(case, fv, tex, None, keep=cfg.check)
            d.update(
                mode="full",
                estimate=est,
                fwd=summarize([res.fwd]),
                bwd=summarize([res.bwd]),
                total=summarize([res.total]),
                peak_mem_bytes=res.peak_bytes,
                repeats=1,
            )
            if ref is not None and cfg.check:
                d["check"] = compare(ref, kept)
            log(f"  dense full: fwd {res.fwd:.2f} s  bwd {res.bwd:.2f} s  total {res.total:.2f} s")
        else:
            d["full_skipped"] = (
                f"estimated {est_total:.0f} s > dense_full_budget_s={cfg.dense_full_budget_s:.0f} s; "
                "reported as an estimate"
            )
            log(f"  dense: full run skipped ({d['full_skipped']})")
    n = case.batch * case.pixels * case.faces
    d["ns_per_element"] = d["total"]["median"] / n * 1e9
    d["ns_per_pair"] = d["total"]["median"] / max(1, pairs) * 1e9
    return d


def run_suite(specs: list[C.CaseSpec], cfg: BenchConfig, on_case=None) -> list[dict]:
    """Build and benchmark every case; ``on_case(records)`` is called after each (e.g. to save)."""
    records = []
    for spec in specs:
        try:
            case = C.build(spec, device=cfg.device)
        except C.CaseUnavailable as exc:
            log(f"[{spec.name}] SKIPPED: {exc}")
            records.append({"name": spec.name, "groups": list(spec.groups), "skipped": str(exc), "backends": {}})
            continue
        records.append(bench_case(case, cfg))
        del case
        if on_case is not None:
            on_case(records)
    return records
