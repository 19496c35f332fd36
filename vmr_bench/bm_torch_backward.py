"""The torch backend's hand-written backward against its autograd reference path, fwd + bwd, one run.

    python -m vmr_bench.bm_torch_backward [--cases sphere1280-b8-128,...] [--repeats 7] [--device cpu]

Per case (``vmr_bench.cases``; the loss is ``((rgba - target) ** 2).sum()``, through alpha and RGB):

1. both paths once, untimed: outputs and gradients compared (the hand-written one must agree with
   the reference: forward max |diff|, gradients ||g - g_ref|| / ||g_ref||), and the peak memory
   of each (RSS above the level before the call on CPU, ``max_memory_allocated`` on CUDA);
2. ``warmup`` untimed rounds, then ``repeats`` timed rounds; each round runs both paths, in an
   order that alternates round by round, so that the load of a shared machine hits both alike.
   Every run times the forward (rasterize + loss), the backward and the two together.

The speedup is reported two ways from the same rounds: the ratio of the median totals and the
median of the per-round ratios (paired, robust to drift). Prints a Markdown table; writes
``OUT/torch_backward.{md,json}`` (default ``benchmarks/results/<device>``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
from pathlib import Path

import torch

from renderers.backends.torch import function, raster

from . import cases as C
from .timing import PeakMemory, now, release_free_memory, summarize, sync

PATHS = {"autograd": raster.rasterize_autograd, "hand-written": function.rasterize}
DEFAULT_CASES = "sphere1280-b8-64,sphere1280-b8-128,sphere1280-b8-256,cow-b4-128"
# The hand-written path must reproduce the reference (float32: summation order differs).
FWD_TOL = 1e-5
GRAD_REL_TOL = 1e-4


def _step(fn, case: C.Case, times: dict | None = None):
    """One forward + backward of ``fn`` on fresh leaves -> (output, dLoss/dfv, dLoss/dtex)."""
    fv, tex = case.leaves()
    dev = fv.device
    sync(dev)
    t0 = now()
    out = fn(fv, tex, case.settings)
    loss = ((out - case.target) ** 2).sum()
    sync(dev)
    t1 = now()
    loss.backward()
    sync(dev)
    t2 = now()
    if times is not None:
        times["fwd"].append(t1 - t0)
        times["bwd"].append(t2 - t1)
        times["total"].append(t2 - t0)
    return out.detach(), fv.grad, tex.grad


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).norm() / b.double().norm().clamp(min=1e-30))


def check(case: C.Case) -> dict:
    """Agreement of the hand-written path with the reference and the peak memory of each (untimed)."""
    results, peaks = {}, {}
    for name, fn in PATHS.items():
        release_free_memory()
        with PeakMemory(case.face_vertices.device) as mem:
            results[name] = _step(fn, case)
        peaks[name] = mem.peak_bytes
    ref, new = results["autograd"], results["hand-written"]
    fwd = float((new[0] - ref[0]).abs().max())
    g_fv, g_tex = _rel(new[1], ref[1]), _rel(new[2], ref[2])
    return dict(fwd_max_abs=fwd, grad_fv_rel=g_fv, grad_tex_rel=g_tex, peak_bytes=peaks,
                ok=fwd <= FWD_TOL and g_fv <= GRAD_REL_TOL and g_tex <= GRAD_REL_TOL)  # fmt: skip


def time_case(case: C.Case, repeats: int, warmup: int) -> dict:
    """Interleaved timed rounds of both paths (order alternating) -> per path summaries and ratios."""
    times = {name: {"fwd": [], "bwd": [], "total": []} for name in PATHS}
    order = list(PATHS)
    for i in range(warmup + repeats):
        for name in order if i % 2 == 0 else order[::-1]:
            _step(PATHS[name], case, times[name] if i >= warmup else None)
    old, new = times["autograd"], times["hand-written"]
    per_round = [o / n for o, n in zip(old["total"], new["total"])]
    return dict(
        times={name: {k: summarize(v) for k, v in t.items()} for name, t in times.items()},
        speedup_of_medians=statistics.median(old["total"]) / statistics.median(new["total"]),
        speedup_per_round=summarize(per_round),
        fwd_speedup=statistics.median(old["fwd"]) / statistics.median(new["fwd"]),
        bwd_speedup=statistics.median(old["bwd"]) / statistics.median(new["bwd"]),
    )


def markdown(rows: list[dict], meta: dict) -> str:
    ms = 1e3
    lines = [
        f"Torch backend, hand-written backward vs autograd reference: {meta['device_name']}, torch "
        f"{meta['torch']}, {meta['threads']} threads, n = {meta['repeats']} interleaved rounds per case "
        f"(load average {meta['load_before'][0]:.1f} before, {meta['load_after'][0]:.1f} after).",
        "",
        f"Command: `{meta['command']}`",
        "",
        "| case | pairs | autograd fwd / bwd / total ms | hand-written fwd / bwd / total ms | speedup (medians) "
        "| speedup per round (median, min-max) | peak MB autograd / hand | check |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        t = r["timing"]["times"]
        o, n = t["autograd"], t["hand-written"]
        pr = r["timing"]["speedup_per_round"]
        c = r["check"]
        pk = c["peak_bytes"]
        lines.append(
            f"| {r['case']} | {r['pairs']:,} | {o['fwd']['median'] * ms:.0f} / {o['bwd']['median'] * ms:.0f} / "
            f"{o['total']['median'] * ms:.0f} | {n['fwd']['median'] * ms:.0f} / {n['bwd']['median'] * ms:.0f} / "
            f"{n['total']['median'] * ms:.0f} | {r['timing']['speedup_of_medians']:.2f}x | {pr['median']:.2f}x "
            f"({pr['min']:.2f}-{pr['max']:.2f}) | {pk['autograd'] / 2**20:.0f} / {pk['hand-written'] / 2**20:.0f} | "
            f"{'PASS' if c['ok'] else 'FAIL'} (fwd {c['fwd_max_abs']:.1e}, grad {max(c['grad_fv_rel'], c['grad_tex_rel']):.1e}) |"
        )  # fmt: skip
    lines.append("")
    lines.append("Target (issue 15): hand-written fwd + bwd >= 2x the autograd path; "
                 + ", ".join(f"{r['case']} {'PASS' if r['timing']['speedup_per_round']['median'] >= 2 else 'FAIL'}"
                             for r in rows) + " (per-round median).")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default=DEFAULT_CASES, help="comma list of case names (vmr_bench.cases)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--out", default=None, help="directory of torch_backward.{md,json} (default benchmarks/results/<device>)")
    a = p.parse_args(argv)
    if a.repeats < 5:
        raise ValueError(f"--repeats={a.repeats}: expected at least 5 timed rounds")
    if a.threads is not None:
        torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    specs = C.select(C.standard_specs(device=a.device), a.cases)
    meta = dict(
        device=str(dev), device_name=torch.cuda.get_device_name(dev) if dev.type == "cuda" else platform.processor()
        or platform.machine(), torch=torch.__version__, threads=torch.get_num_threads(), repeats=a.repeats,
        warmup=a.warmup, cpu_count=os.cpu_count(), load_before=os.getloadavg(),
        command=" ".join(["python -m vmr_bench.bm_torch_backward", *(sys.argv[1:] if argv is None else argv)]),
    )  # fmt: skip
    rows = []
    for spec in specs:
        try:
            case = C.build(spec, device=dev)
        except C.CaseUnavailable as err:
            print(f"skip {spec.name}: {err}", file=sys.stderr)
            continue
        print(f"{spec.name} ...", file=sys.stderr, flush=True)
        rows.append(dict(case=spec.name, pairs=C.relevant_pairs(case), describe=case.describe(), check=check(case),
                         timing=time_case(case, a.repeats, a.warmup)))  # fmt: skip
    meta["load_after"] = os.getloadavg()
    text = markdown(rows, meta)
    print(text)
    out = Path(a.out) if a.out else Path(__file__).resolve().parents[1] / "benchmarks" / "results" / dev.type
    out.mkdir(parents=True, exist_ok=True)
    (out / "torch_backward.md").write_text(text)
    (out / "torch_backward.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=2))
    print(f"wrote {out / 'torch_backward.md'} and .json", file=sys.stderr)
    return 0 if all(r["check"]["ok"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
