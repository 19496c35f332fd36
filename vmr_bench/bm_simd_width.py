"""How much of Dr.Jit's CPU lead over Warp is SIMD width: drjit timed at several LLVM vector widths.

``python -m vmr_bench.bm_simd_width --cases sphere1280-b8-128,cow-b4-256 --widths 16,8,4,2 --threads 1``

Dr.Jit's LLVM backend compiles each kernel for packets of ``jit_llvm_vector_width()`` lanes (16 on
an AVX-512 CPU); Warp's CPU kernels are scalar C++ per thread. This tool sets the packet width
through Dr.Jit's C API (``jit_llvm_set_target``, same CPU name and features, only the width
changed) in a fresh process per width, before the first kernel is compiled (the backend's frozen
calls keep the kernels they recorded, so the width cannot change within a process; the packet
width is part of the generated IR, so the on-disk kernel cache holds one entry per width). Each
process times the registered ``drjit`` and ``warp`` backends' fwd + bwd of the benchmark loss in
alternating rounds: warp's column does not depend on the width and shows the machine's drift.
Outputs are checked against the first width's (max abs difference printed).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import pickle
import platform
import subprocess
import sys
import tempfile

import torch

import renderers
from vmr_bench import cases as C
from vmr_bench.bm_interleaved import registered, timed_call
from vmr_bench.timing import apply_run_options


def _core_library():
    import drjit

    return ctypes.CDLL(os.path.join(os.path.dirname(drjit.__file__), "libdrjit-core.so"))


def llvm_target(lib) -> tuple[bytes, bytes, int]:
    """(cpu name, feature string, vector width) of Dr.Jit's LLVM backend."""
    cpu, feat, width = lib._Z19jit_llvm_target_cpuv, lib._Z24jit_llvm_target_featuresv, lib._Z21jit_llvm_vector_widthv
    cpu.restype = feat.restype = ctypes.c_char_p
    width.restype = ctypes.c_uint32
    return cpu(), feat(), int(width())


def set_llvm_width(lib, cpu: bytes, features: bytes, width: int) -> None:
    fn = lib._Z19jit_llvm_set_targetPKcS0_j
    fn.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    fn(cpu, features, width)
    got = llvm_target(lib)[2]
    if got != width:
        raise RuntimeError(f"Dr.Jit kept vector width {got} after asking for {width}")


def _time_one_width(case_names: list[str], width: int, repeats: int) -> list[dict]:
    """In this process: set the packet width, then time drjit and warp on each case."""
    renderers.registry.get("drjit")  # initialises the LLVM backend (no kernel compiled yet)
    lib = _core_library()
    cpu, features, _ = llvm_target(lib)
    set_llvm_width(lib, cpu, features, width)
    specs = {s.name: s for s in C.standard_specs()}
    drjit, warp = registered("drjit"), registered("warp")
    rows = []
    for name in case_names:
        case = C.build(specs[name])
        fv, tex = case.leaves()
        out = timed_call(drjit, case, fv, tex)[3:]
        timed_call(drjit, case, fv, tex)
        timed_call(warp, case, fv, tex)
        timed_call(warp, case, fv, tex)
        t_dj, t_wp = [], []
        for i in range(repeats):
            for f in (drjit, warp) if i % 2 == 0 else (warp, drjit):
                (t_dj if f is drjit else t_wp).append(timed_call(f, case, fv, tex)[2])
        rows.append({"case": name, "width": width, "drjit_ms": float(torch.tensor(t_dj).median()) * 1e3,
                     "warp_ms": float(torch.tensor(t_wp).median()) * 1e3, "out": [t.numpy() for t in out]})  # fmt: skip
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default="sphere1280-b8-128,cow-b4-256", help="comma list of case names")
    p.add_argument("--widths", default="16,8,4,2", help="comma list of LLVM packet widths (the first is the base)")
    p.add_argument("--repeats", type=int, default=9, help="timed rounds per case and width (default 9)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads of torch, warp and Dr.Jit")
    p.add_argument("--json", default=None, help="also write the rows (without outputs) to this JSON file")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)  # internal: PICKLE_PATH of one width's run
    a = p.parse_args(argv)
    apply_run_options(p, a)
    try:
        widths = [int(w) for w in a.widths.split(",")]
    except ValueError:
        p.error(f"--widths={a.widths}: expected a comma list of integers")
    if any(w < 1 or w & (w - 1) for w in widths):
        p.error(f"--widths={a.widths}: expected powers of two")
    if 1 in widths:  # Dr.Jit refuses the backend's packet scatter-adds at width 1 (jitc_llvm_permute_n)
        p.error(f"--widths={a.widths}: the drjit backend needs a packet width of at least 2")
    specs = {s.name for s in C.standard_specs()}
    names = a.cases.split(",")
    bad = [n for n in names if n not in specs]
    if bad:
        p.error(f"--cases: unknown {bad}; known: {sorted(specs)}")
    if a.child:
        with open(a.child, "wb") as f:
            pickle.dump(_time_one_width(names, widths[0], a.repeats), f)
        return 0
    print(f"# bm_simd_width: {' '.join(sys.argv[1:]) if argv is None else ' '.join(argv)}; load {os.getloadavg()}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="vmr-simd-") as tmp:
        for w in widths:
            path = os.path.join(tmp, f"w{w}.pkl")
            cmd = [sys.executable, "-m", "vmr_bench.bm_simd_width", "--cases", a.cases, "--widths", str(w),
                   "--repeats", str(a.repeats), "--child", path] + (["--threads", str(a.threads)] if a.threads else [])  # fmt: skip
            subprocess.run(cmd, check=True)
            with open(path, "rb") as f:
                rows += pickle.load(f)
    print("| case | LLVM width | drjit fwd+bwd ms | warp fwd+bwd ms | warp / drjit | drjit max diff to first width (rgba, d fv, d tex) |")
    print("|---|---:|---:|---:|---:|---|")
    for name in names:
        mine = [r for r in rows if r["case"] == name]
        for r in mine:
            diff = ", ".join(f"{abs(x - y).max():.2g}" for x, y in zip(r["out"], mine[0]["out"]))
            print(f"| {name} | {r['width']} | {r['drjit_ms']:.1f} | {r['warp_ms']:.1f} | {r['warp_ms'] / r['drjit_ms']:.2f} | {diff} |")
    print(f"# load average at end {os.getloadavg()}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"argv": sys.argv[1:] if argv is None else list(argv), "cpu": platform.processor() or platform.machine(),
                       "rows": [{k: v for k, v in r.items() if k != "out"} for r in rows]}, f, indent=1)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
