"""What every command-line module shares: argparse types and the torch thread policy.

Model-side packages (``vmr.adapt``, ``vmr.model``) use these without importing ``vmr.cli``.
"""

from __future__ import annotations

import argparse
import os


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return n


def image_size(text: str) -> int | tuple[int, int]:
    """argparse type: S (a square image) or H,W (also HxW), each >= 1."""
    try:
        parts = [int(p) for p in text.lower().replace("x", ",").split(",")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or min(parts) < 1:
        raise argparse.ArgumentTypeError(f"expected S or H,W (positive integers), got {text!r}")
    return parts[0] if len(parts) == 1 else (parts[0], parts[1])


# ---------------------------------------------------------------------------------------------
# threads


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def configure_threads(requested: int | None = None) -> int:
    """Set torch's intra-op threads: ``requested`` (``--threads``, which also sets the warp
    backend's ``VMR_WARP_THREADS``), else ``$OMP_NUM_THREADS``, else :func:`usable_cores`.
    Returns the number set."""
    import torch

    if requested is not None:
        n = requested
        os.environ["VMR_WARP_THREADS"] = str(n)
    else:
        env = os.environ.get("OMP_NUM_THREADS", "").strip()
        n = int(env) if env.isdigit() and int(env) > 0 else usable_cores()
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n
