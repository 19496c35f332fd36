"""Old-versus-new timing of kernel backends in ONE interleaved run (for noisy, shared machines).

``python -m vmr_bench.bm_interleaved --cases sphere1280-b8-128,cow-b4-256 --repeats 15 --threads 1
--variants warp@REV,warp,drjit@REV,drjit``

A variant is a registered backend name (the working tree's code) or ``NAME@REV``: the package
``renderers/backends/NAME`` as of git revision REV, extracted with ``git archive`` into a temporary
folder and imported as ``renderers.backends.NAME_at_REV`` (its relative imports resolve to the
working tree's ``renderers``). Every round runs every variant once, in alternating order, on the
same inputs; the table gives medians of fwd, bwd and fwd + bwd, each variant's ratio to the first
one, and the largest absolute differences of rgba and of both gradients from the first variant's.
``--threads`` sets torch's, the warp backend's and Dr.Jit's CPU threads (1 gives the steadiest
ratios on a shared machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import io
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import torch

import renderers
from vmr_bench import cases as C
from vmr_bench.timing import apply_run_options

ROOT = Path(__file__).resolve().parents[1]
_BACKEND_CLASS = {"warp": ("backend", "WarpRenderer"), "drjit": ("renderer", "DrJitRenderer")}


def _snapshot(name: str, rev: str, into: Path):
    """The backend package ``name`` at git revision ``rev`` as a renderer object."""
    if name not in _BACKEND_CLASS:
        raise ValueError(f"--variants {name}@{rev}: only {sorted(_BACKEND_CLASS)} can be taken from a revision")
    path = f"renderers/backends/{name}"
    try:
        blob = subprocess.run(["git", "-C", str(ROOT), "archive", rev, path], check=True, capture_output=True).stdout
    except subprocess.CalledProcessError as exc:
        raise ValueError(f"--variants {name}@{rev}: git archive failed: {exc.stderr.decode().strip()}") from None
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(into, filter="data")
    mod_name = f"{name}_at_{rev.replace('-', '_').replace('~', '_').replace('^', '_')}"
    pkg_dir = into / path
    spec = importlib.util.spec_from_file_location(f"renderers.backends.{mod_name}", pkg_dir / "__init__.py",
                                                  submodule_search_locations=[str(pkg_dir)])  # fmt: skip
    pkg = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = pkg
    renderers.registry.get(name)  # the registered backend's loader sets its library up (warp.init, LLVM)
    module, cls = _BACKEND_CLASS[name]
    return getattr(importlib.import_module(f"{spec.name}.{module}"), cls)()


def registered(name: str):
    """rasterize(fv, tex, settings) of the registered backend ``name`` (the working tree's code)."""
    return lambda fv, tex, settings: renderers.rasterize(fv, tex, settings, renderer=name)


def timed_call(render, case: C.Case, fv: torch.Tensor, tex: torch.Tensor):
    """One fwd + bwd of the benchmark loss -> (fwd s, bwd s, total s, rgba, d fv, d tex)."""
    fv.grad = tex.grad = None
    t0 = time.perf_counter()
    rgba = render(fv, tex, case.settings)
    loss = ((rgba - case.target) ** 2).sum()
    t1 = time.perf_counter()
    loss.backward()
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, t2 - t0, rgba.detach(), fv.grad.clone(), tex.grad.clone()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default="sphere1280-b8-128,cow-b4-256", help="comma list of case names")
    p.add_argument("--variants", required=True, help="comma list: backend names or NAME@REV (the first is the base)")
    p.add_argument("--repeats", type=int, default=11, help="interleaved rounds per case (default 11)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads of torch, warp and Dr.Jit")
    p.add_argument("--rgb-mode", choices=("softmax", "hard"), default=None,
                   help="the cases' rgb_mode instead of their own (softmax)")  # fmt: skip
    a = p.parse_args(argv)
    apply_run_options(p, a)
    specs = {s.name: s for s in C.standard_specs()}
    bad = [n for n in a.cases.split(",") if n not in specs]
    if bad:
        p.error(f"--cases: unknown {bad}; known: {sorted(specs)}")
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    with tempfile.TemporaryDirectory(prefix="vmr-bm-") as tmp:
        renders = {}
        for v in variants:
            if "@" in v:
                name, rev = v.split("@", 1)
                renders[v] = _snapshot(name, rev, Path(tmp) / rev.replace("/", "_")).rasterize
            else:
                renders[v] = registered(v)
        print(f"# bm_interleaved: {' '.join(sys.argv[1:]) if argv is None else ' '.join(argv)}")
        print(f"# load average at start {os.getloadavg()}, torch threads {torch.get_num_threads()}")
        print("| case | variant | fwd ms | bwd ms | fwd+bwd ms | ratio | max diff (rgba, d fv, d tex) |")
        print("|---|---|---:|---:|---:|---:|---|")
        for name in a.cases.split(","):
            case = C.build(specs[name])
            if a.rgb_mode is not None:
                case = dataclasses.replace(case, settings=case.settings.replace(rgb_mode=a.rgb_mode))
            fv, tex = case.leaves()
            outs, times = {}, {v: [] for v in variants}
            for v in variants:  # first calls (compilation, caches) and one warm-up, untimed
                outs[v] = timed_call(renders[v], case, fv, tex)[3:]
                timed_call(renders[v], case, fv, tex)
            for i in range(a.repeats):
                for v in variants if i % 2 == 0 else variants[::-1]:
                    times[v].append(timed_call(renders[v], case, fv, tex)[:3])
            med = {v: torch.tensor(times[v], dtype=torch.float64).median(0).values * 1e3 for v in variants}
            base = variants[0]
            for v in variants:
                diff = ", ".join(f"{float((x - y).abs().max()):.2g}" for x, y in zip(outs[v], outs[base]))
                m = med[v]
                print(f"| {name} | {v} | {m[0]:.1f} | {m[1]:.1f} | {m[2]:.1f} | {m[2] / med[base][2]:.3f} | {diff} |")
        print(f"# load average at end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
