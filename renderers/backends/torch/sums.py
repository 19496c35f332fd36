"""Sums of rows into a target by index, in one fixed order on every device.

``index_add_`` adds in index order on the CPU, but with atomics (an order that varies run to run)
on CUDA. ``index_put_(..., accumulate=True)`` on CUDA sorts the indices stably and adds each
target's rows in that order (PyTorch's own deterministic ``index_add`` on CUDA), so the default
path's per-pixel, per-face and per-texel float sums use it there.
"""

from __future__ import annotations

import torch


def fixed_order_put(device: torch.device) -> bool:
    """Whether :func:`add_rows_` sums through the sorted ``index_put_`` on this device (CUDA) rather
    than ``index_add_`` (CPU; both in index order)."""
    return device.type == "cuda"


def add_rows_(target: torch.Tensor, index: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """target (N, ...) += src (K, ...) rows by index (K,) int64, in place, in a fixed order.

    Concretely, target[index[k]] += src[k] for k = 0 .. K - 1, repeated indices summed in order of
    k on the CPU and in one order that does not change from run to run on CUDA. Returns target."""
    if fixed_order_put(target.device):
        return target.index_put_((index,), src, accumulate=True)
    return target.index_add_(0, index, src)
