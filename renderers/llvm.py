"""The project's one libLLVM finder and probe for Dr.Jit, without importing drjit in this process.

Dr.Jit's LLVM backend loads ``libLLVM`` when drjit is imported (``DRJIT_LIBLLVM_PATH``, else the
first one the loader finds). Debian ships several; with LLVM 14 and 15 Dr.Jit's JIT aborts the
whole process, so a bad one cannot be caught by ``try``. Hence:

1. :func:`configure_llvm_path` points ``DRJIT_LIBLLVM_PATH`` at a libLLVM >= 18 when it is unset
   (it must run before ``import drjit`` anywhere in the process, Mitsuba included; afterwards
   the process keeps the library it loaded);
2. :func:`probe` imports drjit in a *subprocess*, reads ``dr.detail.llvm_version()`` and runs one
   tiny kernel; a crash there costs nothing. The result is cached per process;
3. :func:`require_llvm` is the guard for code about to JIT on the CPU: both steps, then a
   ``RuntimeError`` with the fix instead of a crash.

Users: the drjit backend (``renderers/backends/drjit``, through its ``llvm`` module), the Mitsuba
reference (:mod:`renderers.reference.mitsuba`), the Mitsuba data renderer
(``vmr.data.render_mitsuba``) and the tests' ``conftest.py``. This module is public so that all of
them import it without reaching into a backend, and it never imports drjit, so ``import
renderers`` stays cheap and safe.
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
from dataclasses import dataclass

# Dr.Jit 1.5 needs an LLVM with the new pass manager and opaque pointers; 14/15 crash, 18+ work.
MIN_LLVM_MAJOR = 18
FIX_HINT = "fix: apt-get install libllvm19 and/or set DRJIT_LIBLLVM_PATH=/path/to/libLLVM-19.so"

_CANDIDATE_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM-{v}.so*",
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.{v}*",
    "/usr/lib/aarch64-linux-gnu/libLLVM-{v}.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.{v}*",
    "/usr/lib/llvm-{v}/lib/libLLVM*.so*",
)
_PREFERRED_VERSIONS = (19, 18, 20, 21)


def find_libllvm() -> str | None:
    """Path of an installed libLLVM of a version Dr.Jit works with (19, then 18, 20, 21), or None."""
    for version in _PREFERRED_VERSIONS:
        for pattern in _CANDIDATE_GLOBS:
            for path in sorted(glob.glob(pattern.format(v=version))):
                if os.path.isfile(path) and not path.endswith(".a"):
                    return path
    return None


def configure_llvm_path() -> str | None:
    """Set ``DRJIT_LIBLLVM_PATH`` to a suitable libLLVM if it is unset and drjit is not imported yet
    (afterwards the process keeps what it loaded, so the variable is left alone); return its value."""
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current or "drjit" in sys.modules:
        return current
    path = find_libllvm()
    if path is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


@dataclass(frozen=True)
class ProbeResult:
    """What the subprocess probe found. ``ok`` is True when drjit imports, its LLVM backend is
    >= MIN_LLVM_MAJOR and a tiny kernel ran and returned the right value."""

    ok: bool
    llvm_version: tuple[int, int, int] | None
    libllvm_path: str | None
    message: str
    cuda: bool = False  # Dr.Jit's CUDA backend is usable (independent of LLVM)


_PROBE_SRC = r"""
import json, sys
out = {"stage": "import"}
try:
    import drjit as dr
    out["drjit"] = dr.__version__
    out["cuda"] = bool(dr.has_backend(dr.JitBackend.CUDA))
    out["stage"] = "llvm_version"
    out["llvm"] = list(dr.detail.llvm_version()) if dr.has_backend(dr.JitBackend.LLVM) else None
    print(json.dumps(out), flush=True)
    if out["llvm"] is not None and out["llvm"][0] >= MIN_MAJOR:
        from drjit.llvm import Float
        x = dr.arange(Float, 16)
        out["kernel"] = float(dr.sum(x * 2.0 + 1.0)[0])
        print(json.dumps(out), flush=True)
except Exception as exc:
    out["error"] = f"{type(exc).__name__}: {exc}"
    print(json.dumps(out), flush=True)
""".replace("MIN_MAJOR", str(MIN_LLVM_MAJOR))

_CACHE: ProbeResult | None = None


def probe(timeout_s: float = 60.0) -> ProbeResult:
    """Check in a subprocess that Dr.Jit's LLVM backend works here (cached per process).

    :func:`configure_llvm_path` runs first, so after drjit is imported the environment is probed
    as it stands (what this process's drjit saw).
    """
    global _CACHE
    if _CACHE is None:
        configure_llvm_path()
        _CACHE = run_probe(dict(os.environ), timeout_s)
    return _CACHE


def require_llvm(what: str, timeout_s: float = 60.0) -> ProbeResult:
    """:func:`probe`, raising ``RuntimeError("<what> unavailable: <reason and fix>")`` unless it is ok.

    Call it before anything imports drjit to JIT on the CPU (a Mitsuba ``llvm_*`` variant, the
    drjit backend on CPU tensors): a bad libLLVM then gives this error instead of aborting the process.
    """
    result = probe(timeout_s)
    if not result.ok:
        raise RuntimeError(f"{what} unavailable: {result.message}")
    return result


def run_probe(env: dict, timeout_s: float = 60.0) -> ProbeResult:
    """The probe itself, in a fresh interpreter with environment ``env`` (not cached)."""
    path = env.get("DRJIT_LIBLLVM_PATH")
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_SRC], env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return ProbeResult(False, None, path, f"drjit probe failed to run ({exc}); {FIX_HINT}")
    last = None
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            try:
                last = json.loads(line)
            except json.JSONDecodeError:
                pass
    result = _interpret(last, proc.returncode, proc.stderr, path)
    if last is not None and last.get("cuda"):
        result = ProbeResult(result.ok, result.llvm_version, result.libllvm_path, result.message, cuda=True)
    return result


def _interpret(info: dict | None, returncode: int, stderr: str, path: str | None) -> ProbeResult:
    where = f"DRJIT_LIBLLVM_PATH={path!r}" if path else "no libLLVM >= 18 found and DRJIT_LIBLLVM_PATH unset"
    if info is None:
        tail = stderr.strip().splitlines()[-1:] or [""]
        return ProbeResult(False, None, path, f"importing drjit failed (exit {returncode}: {tail[0]}); {FIX_HINT}")
    if "error" in info and "llvm" not in info:
        return ProbeResult(False, None, path, f"{info['error']} ({where}); {FIX_HINT}")
    version = tuple(info["llvm"]) if info.get("llvm") else None
    if version is None:
        return ProbeResult(False, None, path, f"Dr.Jit found no LLVM backend ({where}); {FIX_HINT}")
    if version[0] < MIN_LLVM_MAJOR:
        return ProbeResult(
            False, version, path,
            f"Dr.Jit loaded LLVM {'.'.join(map(str, version))} ({where}), older than {MIN_LLVM_MAJOR}, "
            f"whose JIT crashes; {FIX_HINT}",
        )
    if info.get("kernel") != 256.0:
        detail = info.get("error") or f"the test kernel crashed (exit {returncode})"
        return ProbeResult(False, version, path, f"LLVM {'.'.join(map(str, version))}: {detail}; {FIX_HINT}")
    return ProbeResult(True, version, path, f"drjit {info.get('drjit')} with LLVM {'.'.join(map(str, version))}")
