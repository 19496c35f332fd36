"""The drjit backend's view of the project's one libLLVM finder and probe, :mod:`renderers.llvm`.

Re-exported (not copied) so the backend, the Mitsuba reference, the data renderer and the tests
share one finder and one per-process probe cache.
"""

from __future__ import annotations

from ...llvm import (
    FIX_HINT,
    MIN_LLVM_MAJOR,
    ProbeResult,
    configure_llvm_path,
    find_libllvm,
    probe,
    require_llvm,
    run_probe,
)

__all__ = [
    "FIX_HINT",
    "MIN_LLVM_MAJOR",
    "ProbeResult",
    "configure_llvm_path",
    "find_libllvm",
    "probe",
    "require_llvm",
    "run_probe",
]
