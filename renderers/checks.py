"""Input checks at the protocol boundary: one helper per kind of mistake, each naming the argument.

``check_shape`` binds named dimensions across calls (Kornia's ``KORNIA_CHECK_SHAPE`` idea): the
first tensor that uses "B" fixes B for the others, and the error prints the actual shape.
"""

from __future__ import annotations

import math

import torch

FLOAT_DTYPES = (torch.float32, torch.float64)


def check_tensor(x, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    return x


def check_float(x: torch.Tensor, name: str) -> None:
    if x.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{name}: expected dtype float32 or float64, got {x.dtype}")


def check_shape(x: torch.Tensor, name: str, pattern: tuple, dims: dict | None = None) -> dict:
    """Check ``x.shape`` against ``pattern`` of ints and dimension names; returns the bound names.

    Example: ``check_shape(fv, "face_vertices", ("B", "F", 3, 3))``.
    """
    dims = {} if dims is None else dims
    form = "(" + ", ".join(str(p) for p in pattern) + ")"
    if x.dim() != len(pattern):
        raise ValueError(f"{name}: expected shape {form}, got {tuple(x.shape)} (rank {x.dim()} instead of {len(pattern)})")
    for axis, (want, got) in enumerate(zip(pattern, x.shape)):
        if isinstance(want, int):
            if got != want:
                raise ValueError(f"{name}: expected shape {form}, got {tuple(x.shape)} (dimension {axis} must be {want})")
        elif want in dims and dims[want] != got:
            raise ValueError(
                f"{name}: expected shape {form} with {want}={dims[want]} as in the other inputs, got {tuple(x.shape)}"
            )
        else:
            dims[want] = got
    return dims


def check_finite(x: torch.Tensor, name: str) -> None:
    # fast path: the sum is finite iff no element is NaN or +-inf (a finite sum can't hide one;
    # an overflowing sum of finite values falls through to the exact test)
    if x.numel() and bool(torch.isfinite(x.detach().sum())):
        return
    if not bool(torch.isfinite(x).all()):
        bad = (~torch.isfinite(x)).nonzero()[0].tolist()
        kind = "NaN" if bool(torch.isnan(x).any()) else "Inf"
        raise ValueError(f"{name}: contains {kind} values (first at index {tuple(bad)})")


def check_nonempty(dims: dict, name: str, *keys: str) -> None:
    for k in keys:
        if dims.get(k, 1) < 1:
            raise ValueError(f"{name}: dimension {k} is 0 (an empty batch or mesh cannot be rendered)")


def check_same_device(**tensors: torch.Tensor) -> torch.device:
    devices = {n: t.device for n, t in tensors.items()}
    first = next(iter(devices.values()))
    if any(d != first for d in devices.values()):
        listing = ", ".join(f"{n} on {d}" for n, d in devices.items())
        raise ValueError(f"inputs are on different devices: {listing}; move them to one device")
    return first


def check_index(index: torch.Tensor, name: str, size: int, size_name: str) -> None:
    """An integer index tensor whose values must lie in [0, size)."""
    if index.dtype in FLOAT_DTYPES or index.dtype.is_floating_point or index.dtype == torch.bool:
        raise TypeError(f"{name}: expected an integer tensor, got {index.dtype}")
    if index.numel():
        lo, hi = int(index.min()), int(index.max())
        if lo < 0 or hi >= size:
            raise IndexError(f"{name}: indices must lie in [0, {size}) ({size_name}={size}), found values in [{lo}, {hi}]")


def texels_per_side(t: int, name: str = "textures") -> int:
    """R for a surface texture of R*R texels per face; raises if R*R is not a square."""
    r = math.isqrt(t)
    if t < 1 or r * r != t:
        raise ValueError(f"{name}: surface textures need R*R texels per face, got {t}, which is not a square")
    return r
