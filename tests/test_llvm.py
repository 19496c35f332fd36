"""The project's one libLLVM finder and probe (:mod:`renderers.llvm`), shared by the drjit backend,
the Mitsuba reference, the Mitsuba data renderer and the tests' conftest."""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest

from renderers import llvm
from renderers.backends.drjit import llvm as backend_llvm

FAILED = llvm.ProbeResult(False, (15, 0, 7), "/somewhere/libLLVM-15.so", "LLVM 15 is too old; " + llvm.FIX_HINT)


@pytest.fixture
def failing_probe(monkeypatch):
    """The per-process probe cache holding a failure (no subprocess, nothing imported)."""
    monkeypatch.setattr(llvm, "_CACHE", FAILED)
    return FAILED


def test_backend_uses_the_one_finder():
    for name in backend_llvm.__all__:
        assert getattr(backend_llvm, name) is getattr(llvm, name), name


def test_found_libllvm_passes_the_probe():
    path = llvm.find_libllvm()
    if path is None:
        pytest.skip(f"no libLLVM >= {llvm.MIN_LLVM_MAJOR} installed here ({llvm.FIX_HINT})")
    res = llvm.run_probe({**os.environ, "DRJIT_LIBLLVM_PATH": path})
    assert res.ok, res.message
    assert res.llvm_version[0] >= llvm.MIN_LLVM_MAJOR and res.libllvm_path == path
    assert llvm.require_llvm("test").ok


def test_configure_only_before_drjit_is_imported(monkeypatch):
    path = llvm.find_libllvm()
    if path is None:
        pytest.skip(f"no libLLVM >= {llvm.MIN_LLVM_MAJOR} installed here")
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setitem(sys.modules, "drjit", object())  # drjit "already imported": keep what it loaded
    assert llvm.configure_llvm_path() is None and "DRJIT_LIBLLVM_PATH" not in os.environ
    monkeypatch.delitem(sys.modules, "drjit")
    assert llvm.configure_llvm_path() == path == os.environ["DRJIT_LIBLLVM_PATH"]
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/chosen/by/the/user.so")  # a user's choice is kept
    assert llvm.configure_llvm_path() == "/chosen/by/the/user.so"


def test_require_llvm_raises_with_the_fix(failing_probe):
    with pytest.raises(RuntimeError, match=r"the thing unavailable: LLVM 15 is too old; fix: apt-get install"):
        llvm.require_llvm("the thing")


def test_mitsuba_reference_refuses_a_failed_probe(failing_probe, monkeypatch):
    from renderers.reference import mitsuba as ref

    monkeypatch.setattr(ref, "_MI", None)  # as before the first import
    with pytest.raises(RuntimeError, match="mitsuba reference unavailable: LLVM 15 is too old"):
        ref._mitsuba()
    assert ref.available().startswith("unavailable: mitsuba reference unavailable")


def test_data_renderer_probes_jit_variants_only(failing_probe):
    from vmr.data import render_mitsuba as rm

    with pytest.raises(RuntimeError, match="mitsuba variant 'llvm_ad_rgb' unavailable: LLVM 15 is too old"):
        rm._mitsuba("llvm_ad_rgb")
    with pytest.raises(TypeError, match="variant"):
        rm._mitsuba(None)
    if importlib.util.find_spec("mitsuba") is None:
        pytest.skip("mitsuba is not installed (pip install 'vmr[drjit]')")
    mi = rm._mitsuba("scalar_rgb")  # never JITs: works whatever the probe said
    assert mi.variant() == "scalar_rgb"
