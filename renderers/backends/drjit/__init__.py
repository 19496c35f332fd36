"""The "drjit" backend: the spec's function on Dr.Jit arrays (LLVM on CPU tensors, CUDA on CUDA tensors).

Importing this package registers the backend; drjit itself is imported only by the loader, after
:mod:`.llvm` has pointed Dr.Jit at a working libLLVM and checked it in a subprocess.

Modules, by concern (each imports only those above it):

- ``arrays``: Dr.Jit array types, reduce modes, the cached opaque scalars of a call;
- ``freeze``: recording a phase once per configuration with ``dr.freeze`` and replaying it;
- ``terms``: the spec's per pixel-face terms (steps 2-7) on flat arrays, one lane per pair;
- ``pairs``: pair expansion (faces -> the pixel-face pairs that survive the grown-box test);
- ``passes``: the per-pixel passes (alpha, softmax, z-buffer) of the forward;
- ``backward``: the hand-written backward of the common modes;
- ``renderer``: the torch <-> Dr.Jit glue (the Renderer and its autograd Function).
- ``llvm``: the project's libLLVM finder and probe (``renderers.llvm``), as the loader uses it.
"""

from __future__ import annotations

from ...registry import register
from . import llvm as _llvm

INSTALL_HINT = "pip install 'vmr[drjit]' (drjit==1.5.*, mitsuba==3.9.*) and apt-get install libllvm19"


def _loader():
    import sys

    if "drjit" not in sys.modules:
        _llvm.configure_llvm_path()
    result = _llvm.probe()
    if not result.ok and not result.cuda:
        raise RuntimeError(f"drjit unavailable: {result.message}")
    from .renderer import DrJitRenderer

    # Without a working LLVM the CUDA backend alone still serves CUDA tensors.
    devices = ("cpu", "cuda") if result.ok else ("cuda",)
    return DrJitRenderer(llvm_version=result.llvm_version, devices=devices)


register("drjit", _loader, install_hint=INSTALL_HINT)
