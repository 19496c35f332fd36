"""The renderer protocol and the registry of backends by name.

Each backend package (``renderers/backends/<name>/``) calls :func:`register` when it is
imported, with a loader that imports the heavy dependency lazily. ``import renderers`` thus
works without any optional dependency; :func:`available` says which backends can run and why
the others cannot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch

from .settings import RasterSettings


class BackendUnavailableError(RuntimeError):
    """A backend was asked for whose dependency is missing or broken."""


@runtime_checkable
class Renderer(Protocol):
    """What every backend implements. Inputs reach it already validated (see ``renderers.api``).

    Attributes:
        name: the registry name ("torch", "warp", "drjit").
        devices: device types it runs on, e.g. ("cpu", "cuda").
        supports_float64: whether float64 inputs are computed in float64.
        deterministic: device types on which repeated calls give bit-identical outputs and
            gradients (no floating-point atomics whose order varies run to run).
    """

    name: str
    devices: tuple[str, ...]
    supports_float64: bool
    deterministic: tuple[str, ...]

    def rasterize(self, face_vertices: torch.Tensor, textures: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
        """face_vertices (B, F, 3, 3), textures (B, F, R*R, 3) or (B, F, 3, 3) -> rgba (B, 4, H, W).

        Same dtype and device as the inputs; differentiable w.r.t. both inputs through autograd.
        """
        ...

    def zbuffer(self, face_vertices: torch.Tensor, settings: RasterSettings) -> tuple[torch.Tensor, torch.Tensor]:
        """face_vertices (B, F, 3, 3) -> depth (B, H, W) float and face index (B, H, W) int64, -1 = none."""
        ...


@dataclass
class _Entry:
    name: str
    loader: Callable[[], Renderer]
    install_hint: str
    instance: Renderer | None = None
    error: str | None = None


_REGISTRY: dict[str, _Entry] = {}


def register(name: str, loader: Callable[[], Renderer], install_hint: str = "") -> None:
    """Register backend ``name``. ``loader()`` imports its dependency and returns a Renderer;
    it raises (ImportError, RuntimeError, ...) with a helpful message when it cannot."""
    _REGISTRY[name] = _Entry(name, loader, install_hint)


def _load(entry: _Entry) -> Renderer | None:
    if entry.instance is None and entry.error is None:
        try:
            entry.instance = entry.loader()
        except Exception as exc:  # the reason is kept and reported, never swallowed
            entry.error = f"{type(exc).__name__}: {exc}"
    return entry.instance


def known() -> tuple[str, ...]:
    """Names of every registered backend, available or not."""
    return tuple(_REGISTRY)


def available() -> dict[str, str]:
    """Map each registered backend to "available" or to the reason it is not (with the fix)."""
    out = {}
    for name, entry in _REGISTRY.items():
        inst = _load(entry)
        if inst is not None:
            out[name] = "available"
        else:
            hint = f" (install: {entry.install_hint})" if entry.install_hint else ""
            out[name] = f"unavailable: {entry.error}{hint}"
    return out


def get(name: str, device: str | torch.device | None = None) -> Renderer:
    """The backend registered as ``name``; with ``device``, check that it runs there.

    Raises:
        BackendUnavailableError: unknown name, missing dependency or unsupported device;
            the message lists the available backends and what to install.
    """
    if not isinstance(name, str) and isinstance(name, Renderer):  # (a Protocol check is slow: names first)
        renderer = name
    else:
        entry = _REGISTRY.get(name)
        if entry is None:
            raise BackendUnavailableError(
                f"unknown renderer {name!r}; known: {sorted(_REGISTRY)}; available: {_available_names()}"
            )
        renderer = _load(entry)
        if renderer is None:
            hint = f"; install it with: {entry.install_hint}" if entry.install_hint else ""
            raise BackendUnavailableError(
                f"renderer {name!r} is unavailable ({entry.error}){hint}; available: {_available_names()}"
            )
    if device is not None:
        dev_type = torch.device(device).type
        if dev_type not in renderer.devices:
            raise BackendUnavailableError(
                f"renderer {renderer.name!r} does not run on device {str(device)!r}; it supports {renderer.devices}"
            )
    return renderer


def _available_names() -> list[str]:
    return [n for n, s in available().items() if s == "available"]
