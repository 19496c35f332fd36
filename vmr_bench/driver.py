"""``vmr bench``: time every available rasterizer backend against each other and the dense baseline.

Usage (``vmr`` finds :func:`add_bench_command` through the entry point ``bench`` of the group
``vmr.commands`` in pyproject.toml, without importing this package; ``python -m vmr_bench`` works too)::

    vmr bench                         # full suite, every available backend, ./bench_results/<device>/
    vmr bench --quick                 # small subset, under two minutes
    vmr bench --backends torch,warp --cases sphere1280-b8-128,faces --repeats 7
    vmr bench --device cuda

Writes ``bench.json`` (every number, the machine), ``table.md`` (the table, the targets) and PNG
plots into ``--out`` and prints the table and the targets' PASS/FAIL lines on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

import renderers

from . import bm_raster as BM
from . import cases as C
from . import report as R

# Default output: bench_results/ under the current folder (never inside an installed package);
# the results committed with the code live in benchmarks/results/ (pass --out there to refresh them).
RESULTS_DIR = Path("bench_results")

# What `vmr bench --help` shows (plain text: the module docstring is for readers of the code).
HELP = """Time every available rasterizer backend against each other and the dense baseline.

examples:
  vmr bench                         full suite, every available backend
  vmr bench --quick                 small subset, under two minutes
  vmr bench --backends torch,warp --cases sphere1280-b8-128,faces --repeats 7
  vmr bench --device cuda

Writes bench.json (every number, the machine), table.md (the table, the targets) and PNG plots
into --out (default ./bench_results/<device>/) and prints the table and the targets' PASS/FAIL lines."""


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="a small subset of cases (under two minutes on a 2-core CPU)")
    p.add_argument("--tiny", action="store_true", help="toy sizes of every case (for smoke tests)")
    p.add_argument("--device", default="cpu", help="torch device the cases are built on: cpu (default), cuda, cuda:1")
    p.add_argument("--backends", default=None,
                   help="comma list of backends (default: every one renderers.available() reports)")  # fmt: skip
    p.add_argument("--cases", default=None,
                   help="comma list of case names, groups (standard, faces, pixels) or name prefixes")  # fmt: skip
    p.add_argument("--repeats", type=int, default=None, help="timed runs per case and backend (default 5; quick 3)")
    p.add_argument("--warmup", type=int, default=1, help="untimed warm-up runs after the first call (default 1)")
    p.add_argument("--case-budget", type=float, default=None,
                   help="seconds of timed runs per case and backend; fewer repeats beyond it (default 20; quick 4)")  # fmt: skip
    p.add_argument("--no-dense", action="store_true", help="skip the dense baseline")
    p.add_argument("--dense-full-budget", type=float, default=300.0,
                   help="run the dense baseline in full on the target cases if its estimate is below this many "
                        "seconds (default 300); else report the estimate")  # fmt: skip
    p.add_argument("--dense-subset", type=int, default=None,
                   help="B * P * F elements of the dense pixel subset used for estimates (default 2e6; quick 5e5)")  # fmt: skip
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads before running")
    p.add_argument("--no-check", action="store_true", help="skip the comparison with the torch backend")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--out", default=None, help="output folder (default ./bench_results/<device>[-quick]/)")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--plots-from", default=None, metavar="BENCH_JSON",
                   help="only write the plots of an earlier run's bench.json (e.g. one made without matplotlib) into --out")


def add_bench_command(subparsers) -> argparse.ArgumentParser:
    """Add ``bench`` to an argparse subparsers object; the parsed namespace's ``func(args)`` runs it."""
    p = subparsers.add_parser("bench", help="benchmark the rasterizer backends", description=HELP,
                              formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    _add_arguments(p)
    p.set_defaults(func=run)
    return p


def _backends(arg: str | None, device: str) -> tuple[list[str], dict]:
    avail = renderers.available()
    dev_type = torch.device(device).type
    usable = [n for n, s in avail.items() if s == "available" and dev_type in renderers.get(n).devices]
    if arg is None:
        return usable, avail
    wanted = [b.strip() for b in arg.split(",") if b.strip()]
    bad = [b for b in wanted if b not in usable]
    if bad:
        why = "; ".join(f"{b}: {avail.get(b, 'unknown backend')}" for b in bad)
        raise SystemExit(f"vmr bench: --backends {','.join(bad)} cannot run on {device} ({why}); usable: {usable}")
    return wanted, avail


def run(args: argparse.Namespace) -> int:
    if args.plots_from:
        src = Path(args.plots_from)
        if not src.is_file():
            raise SystemExit(f"vmr bench: --plots-from {src}: no such file")
        records = json.loads(src.read_text())["cases"]
        out = Path(args.out) if args.out else src.parent
        out.mkdir(parents=True, exist_ok=True)
        plots = R.write_plots(records, out)
        print("wrote " + ", ".join(str(p) for p in plots))
        return 0
    if args.threads:
        torch.set_num_threads(args.threads)
    specs = C.standard_specs(tiny=True) if args.tiny else (C.quick_specs() if args.quick else C.standard_specs(device=args.device))
    specs = C.select(specs, args.cases)
    if args.list:
        for s in specs:
            print(f"{s.name:24s} groups={','.join(s.groups):16s} mesh={s.mesh} B={s.batch} S={s.image_size}")
        return 0
    device = str(torch.device(args.device))
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("vmr bench: --device cuda but torch.cuda.is_available() is False")
    backends, avail = _backends(args.backends, device)
    quick = args.quick or args.tiny
    cfg = BM.BenchConfig(
        backends=backends,
        device=device,
        repeats=args.repeats or (3 if quick else 5),
        min_repeats=min(3, args.repeats or 3),
        warmup=args.warmup,
        case_budget_s=args.case_budget or (4.0 if quick else 20.0),
        dense=not args.no_dense,
        dense_full_cases=() if quick else C.TARGET_CASES,
        dense_full_budget_s=args.dense_full_budget,
        dense_subset_elements=args.dense_subset or (500_000 if quick else 2_000_000),
        dense_repeats=2 if quick else 3,
        check=not args.no_check,
    )
    dev_name = torch.device(device).type + ("-quick" if args.quick else "") + ("-tiny" if args.tiny else "")
    out = Path(args.out) if args.out else RESULTS_DIR / dev_name
    out.mkdir(parents=True, exist_ok=True)
    machine = R.machine_info(device)
    BM.log(
        f"vmr bench: backends {backends} on {device}; {len(specs)} case(s); {machine['cpu_model']}, "
        f"torch {machine['torch']} ({machine['torch_threads']} threads); out {out}"
    )
    for n, s in avail.items():
        if s != "available":
            BM.log(f"  (backend {n}: {s})")
    t0 = time.perf_counter()
    payload = {
        "command": "vmr bench " + " ".join(sys.argv[2:] if sys.argv[1:2] == ["bench"] else sys.argv[1:]),
        "machine": machine,
        "config": {k: v for k, v in vars(cfg).items() if k != "extra"},
        "pytorch3d_reference": R.PYTORCH3D_REFERENCE,
        "cases": [],
        "complete": False,
    }

    def save(records):
        payload["cases"] = records
        payload["elapsed_s"] = time.perf_counter() - t0
        R.write_json(out / "bench.json", payload)

    records = BM.run_suite(specs, cfg, on_case=save)
    targets = R.evaluate_targets(records, avail)
    if torch.device(device).type == "cuda":
        targets += R.anchor_targets(records)
    payload.update(cases=records, targets=targets, complete=True, elapsed_s=time.perf_counter() - t0)
    payload["machine"]["loadavg_end"] = list(__import__("os").getloadavg())
    R.write_json(out / "bench.json", payload)
    table = R.markdown_table(records)
    ttext = R.targets_text(targets)
    p3d = R.pytorch3d_text(records)
    lm = machine
    header = (
        f"# vmr bench ({dev_name})\n\n" + (f"{lm['cuda_device']} (CUDA {lm.get('cuda_version')}), " if "cuda_device" in lm else "")
        + f"{lm['cpu_model']}, {lm['cpus_usable']} CPUs, torch {lm['torch']} "
        f"({lm['torch_threads']} threads), warp {lm['warp']}, drjit {lm['drjit']}; device {device}; "
        f"backends: {', '.join(backends)}; load average at start {tuple(round(x, 1) for x in lm['loadavg_start'])}, "
        f"end {tuple(round(x, 1) for x in payload['machine']['loadavg_end'])}; {payload['elapsed_s']:.0f} s\n\n"
    )
    anchor = R.anchor_table(records) if torch.device(device).type == "cuda" else ""
    md = header + table + ("\n" + anchor if anchor else "") + "\n```\n" + ttext + "\n\n" + p3d + "\n```\n"
    (out / "table.md").write_text(md)
    plots = [] if args.no_plots else R.write_plots(records, out)
    print(md)
    print(f"wrote {out / 'bench.json'}, {out / 'table.md'}" + "".join(f", {p.name}" for p in plots))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vmr bench", description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
