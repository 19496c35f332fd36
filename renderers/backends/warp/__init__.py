"""The ``"warp"`` backend: NVIDIA Warp kernels, one source for CPU and CUDA.

- ``kernels.py``: the forward kernels over the tiles' face lists from ``renderers.binning.tile_bins``
  (CUDA: one thread per pixel; CPU: one thread per tile, face-major inside it, bit-identical) and
  the hand-written backward kernel (one thread per face over the pixels of its grown box), for
  float32 and float64.
- ``backend.py``: the renderer object, the ``torch.autograd.Function`` and the launches
  (zero-copy array descriptors; CPU launches split over threads, see ``threads()``).

Importing this package registers the backend; warp itself is imported only by the loader, so
``import renderers`` works without it. Deterministic on both devices: every output and gradient
element is summed in a fixed order (on CUDA a face's bands of rows in per-band slots, then added in
band order).
"""

from __future__ import annotations

from ...registry import register

INSTALL_HINT = "pip install 'vmr[warp]'  (warp-lang==1.19.*)"


def _load():
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from ..._native import drop_native_stderr_lines

    with drop_native_stderr_lines("Could not find or load the NVIDIA CUDA driver"):  # no GPU: CUDA is not asked for
        wp.init()
    from .backend import WarpRenderer

    return WarpRenderer()


register("warp", _load, install_hint=INSTALL_HINT)
