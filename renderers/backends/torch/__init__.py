"""The pure-PyTorch backend: the readable reference every other backend is compared with.

- ``terms.py``: the spec's per pixel-face formulas as broadcastable torch expressions;
- ``raster.py``: the pair-list function through ``terms.py`` with autograd gradients (the slow
  reference, ``rasterize_autograd``; also what double backward differentiates) and the z-buffer;
- ``pairs.py``, ``grads.py``, ``function.py``: the default path, the same function over compacted
  pair sets with a hand-written backward (a ``torch.autograd.Function``), its sums by index in a
  fixed order on every device (``sums.py``);
- ``dense.py``: every pixel against every face, the benchmarks' naive baseline.
"""

from __future__ import annotations

from ...registry import register


class TorchRenderer:
    """Pair-list soft rasterizer in plain PyTorch ops; CPU and CUDA, float32 and float64."""

    name = "torch"
    devices = ("cpu", "cuda")
    supports_float64 = True
    # hand-written first-order backward (function.py); under create_graph=True it differentiates the
    # autograd reference path (raster.py) instead, so second derivatives are exact
    supports_double_backward = True
    # every float sum by index in a fixed order: index_add_ on the CPU, sorted index_put_ on CUDA (sums.py)
    deterministic = ("cpu", "cuda")

    def rasterize(self, face_vertices, textures, settings):
        from .function import rasterize

        return rasterize(face_vertices, textures, settings)

    def zbuffer(self, face_vertices, settings):
        from .raster import zbuffer

        return zbuffer(face_vertices, settings)

    def __repr__(self) -> str:
        return "TorchRenderer()"


register("torch", TorchRenderer, install_hint="")
