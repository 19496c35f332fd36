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


class BackendSettingError(ValueError):
    """A backend's loader found one of its settings (an environment variable) malformed: the
    backend is unavailable until the setting is fixed, and no install hint applies."""


@runtime_checkable
class Renderer(Protocol):
    """What every backend implements. Inputs reach it already validated (see ``renderers.api``):
    users reach a backend only through :func:`get`'s :class:`Backend` handle or the public
    ``renderers.rasterize`` / ``renderers.zbuffer``, never through these methods directly.

    Attributes:
        name: the registry name ("torch", "warp", "drjit").
        devices: device types it runs on, e.g. ("cpu", "cuda").
        supports_float64: whether float64 inputs are computed in float64.
        supports_double_backward: whether the gradient is itself differentiable
            (``torch.autograd.grad(..., create_graph=True)``: gradient penalties, Hessian-vector
            products). A backend without it raises ``RuntimeError`` naming itself when asked;
            it never returns a gradient that silently lacks the second-order terms
            (tests/conformance/test_double_backward.py checks both).
        deterministic: device types on which repeated calls give bit-identical outputs and
            gradients (no floating-point atomics whose order varies run to run).

    Optional: ``reentrant(settings) -> tuple[str, ...]``, the device types on which, in those
    settings' modes, backward passes of one forward call give bit-identical gradients (what
    gradcheck's reentrancy check runs) although repeated forward calls may not; see
    :meth:`Backend.reentrant`.
    """

    name: str
    devices: tuple[str, ...]
    supports_float64: bool
    supports_double_backward: bool
    deterministic: tuple[str, ...]

    def rasterize(self, face_vertices: torch.Tensor, textures: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
        """face_vertices (B, F, 3, 3), textures (B, F, R*R, 3) or (B, F, 3, 3) -> rgba (B, 4, H, W).

        Same dtype and device as the inputs; differentiable w.r.t. both inputs through autograd.
        With ``settings.channels == "alpha"``: textures is None -> alpha (B, 1, H, W), computed
        without any RGB work (``RasterSettings`` says what that skips).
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
    setting_error: bool = False  # the error is a malformed setting: no install hint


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
            entry.setting_error = isinstance(exc, BackendSettingError)
    return entry.instance


def _hint(entry: _Entry, form: str) -> str:
    """The install hint of an unavailable backend in ``form`` ("{}" for the hint), or ""."""
    return form.format(entry.install_hint) if entry.install_hint and not entry.setting_error else ""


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
            out[name] = f"unavailable: {entry.error}{_hint(entry, ' (install: {})')}"
    return out


def _lookup(name, device: str | torch.device | None = None) -> Renderer:
    """The raw backend object registered as ``name`` (or ``name`` itself, a Renderer or a
    :class:`Backend` handle); with ``device``, check that it runs there. Internal: its
    ``rasterize`` / ``zbuffer`` skip validation, so only ``renderers.api`` calls it.

    Raises:
        BackendUnavailableError: unknown name, missing dependency or unsupported device;
            the message lists the available backends and what to install.
    """
    if isinstance(name, Backend):
        renderer = name._impl
    elif not isinstance(name, str) and isinstance(name, Renderer):  # (a Protocol check is slow: names first)
        renderer = name
    else:
        entry = _REGISTRY.get(name)
        if entry is None:
            raise BackendUnavailableError(
                f"unknown renderer {name!r}; known: {sorted(_REGISTRY)}; available: {_available_names()}"
            )
        renderer = _load(entry)
        if renderer is None:
            raise BackendUnavailableError(
                f"renderer {name!r} is unavailable ({entry.error}){_hint(entry, '; install it with: {}')}; "
                f"available: {_available_names()}"
            )
    if device is not None:
        dev_type = torch.device(device).type
        if dev_type not in renderer.devices:
            raise BackendUnavailableError(
                f"renderer {renderer.name!r} does not run on device {str(device)!r}; it supports {renderer.devices}"
            )
    return renderer


class Backend:
    """The public handle of one backend (what :func:`get` returns).

    It carries the backend's description (``name``, ``devices``, ``supports_float64``,
    ``deterministic``, and every other plain attribute the backend declares, e.g.
    ``supports_double_backward`` or drjit's ``llvm_version``) and the two entry points, which validate their inputs through
    ``renderers.api`` before the backend runs:

    - ``rasterize(face_vertices (B, F, 3, 3), textures, settings=None, **overrides) -> rgba (B, 4, H, W)``
    - ``zbuffer(face_vertices (B, F, 3, 3), settings=None, **overrides) -> (depth (B, H, W), index (B, H, W))``

    (see :func:`renderers.api.rasterize` / :func:`renderers.api.zbuffer`). The backend's own
    methods, which expect validated inputs, are not reachable through the handle.
    """

    __slots__ = ("_impl",)

    def __init__(self, impl: Renderer):
        object.__setattr__(self, "_impl", impl)

    # Every member of the Renderer protocol is defined on the class, not only reached through
    # __getattr__: from Python 3.12 on, isinstance(handle, Renderer) looks members up statically
    # (inspect.getattr_static), which never calls __getattr__.
    name = property(lambda self: self._impl.name)
    devices = property(lambda self: tuple(self._impl.devices))
    supports_float64 = property(lambda self: bool(self._impl.supports_float64))
    supports_double_backward = property(lambda self: bool(self._impl.supports_double_backward))
    deterministic = property(lambda self: tuple(self._impl.deterministic))

    def reentrant(self, settings: RasterSettings) -> tuple[str, ...]:
        """Device types on which backward passes of one forward call in ``settings``' modes give
        bit-identical gradients (``retain_graph``; gradcheck's reentrancy check): those of
        ``deterministic`` and those the backend's own ``reentrant(settings)`` names (a backend
        whose forward sums vary run to run but whose backward sums in a fixed order)."""
        own = getattr(self._impl, "reentrant", None)
        extra = tuple(own(settings)) if callable(own) else ()
        return tuple(dict.fromkeys(self.deterministic + extra))

    def rasterize(self, face_vertices: torch.Tensor, textures: torch.Tensor, settings: RasterSettings | None = None,
                  **overrides) -> torch.Tensor:  # fmt: skip
        """Validated soft rasterization on this backend: :func:`renderers.api.rasterize`."""
        from .api import rasterize

        return rasterize(face_vertices, textures, settings, renderer=self, **overrides)

    def zbuffer(self, face_vertices: torch.Tensor, settings: RasterSettings | None = None,
                **overrides) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        """Validated hard z-buffer on this backend: :func:`renderers.api.zbuffer`."""
        from .api import zbuffer

        return zbuffer(face_vertices, settings, renderer=self, **overrides)

    def __getattr__(self, attr: str):
        # only reached for names not defined above: the backend's plain (non-callable) attributes
        if attr.startswith("_"):
            raise AttributeError(attr)
        value = getattr(self._impl, attr)
        if callable(value):
            raise AttributeError(
                f"{attr!r} of backend {self._impl.name!r} is not part of the public API; "
                "use renderers.rasterize / renderers.zbuffer (or this handle's rasterize / zbuffer)"
            )
        return value

    def __setattr__(self, attr, value):
        raise AttributeError("a backend handle is read-only")

    def __eq__(self, other) -> bool:
        return isinstance(other, Backend) and other._impl is self._impl

    def __hash__(self) -> int:
        return hash(id(self._impl))

    def __repr__(self) -> str:
        return f"Backend({self._impl.name!r})"


def get(name, device: str | torch.device | None = None) -> Backend:
    """The public handle of the backend registered as ``name``; with ``device``, check that it runs there.

    ``name`` may also be a :class:`Backend` (returned as is) or an object implementing
    :class:`Renderer` (wrapped). The handle's ``rasterize`` and ``zbuffer`` validate their
    inputs exactly as :func:`renderers.rasterize` and :func:`renderers.zbuffer` do.

    Raises:
        BackendUnavailableError: unknown name, missing dependency or unsupported device;
            the message lists the available backends and what to install.
    """
    if isinstance(name, Backend):
        _lookup(name, device)
        return name
    return Backend(_lookup(name, device))


def _available_names() -> list[str]:
    return [n for n, s in available().items() if s == "available"]
