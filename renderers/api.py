"""The public entry points: validate once, then dispatch to a backend by name.

:func:`rasterize` and :func:`zbuffer` are the only way to a backend's computation: the handle
that ``renderers.get(name)`` returns calls them too (``renderers.registry.Backend``).
"""

from __future__ import annotations

import torch

from . import checks
from .registry import Backend, Renderer, _lookup
from .settings import RasterSettings

# Per-pixel values a call may hold at once: RGBA out, ~12 accumulators, and their gradients.
_PIXEL_STATE_VALUES = 48


def _settings(settings: RasterSettings | None, overrides: dict) -> RasterSettings:
    if settings is None:
        settings = RasterSettings(**overrides)
    elif overrides:
        settings = settings.replace(**overrides)
    if not isinstance(settings, RasterSettings):
        raise TypeError(f"settings: expected RasterSettings, got {type(settings).__name__}")
    return settings


def validate_face_vertices(face_vertices, settings: RasterSettings) -> dict:
    checks.check_tensor(face_vertices, "face_vertices")
    checks.check_float(face_vertices, "face_vertices")
    dims = checks.check_shape(face_vertices, "face_vertices", ("B", "F", 3, 3))
    checks.check_nonempty(dims, "face_vertices", "B", "F")
    checks.check_finite(face_vertices, "face_vertices")
    b, h, w = dims["B"], settings.height, settings.width
    need_mb = b * h * w * _PIXEL_STATE_VALUES * face_vertices.element_size() / 2**20
    if need_mb > settings.max_memory_mb:
        raise ValueError(
            f"image_size={settings.image_size} with batch {b} needs about {need_mb:.0f} MiB of per-pixel state, "
            f"over RasterSettings.max_memory_mb={settings.max_memory_mb:.0f}; render fewer or smaller images "
            "or raise max_memory_mb"
        )
    return dims


def validate_textures(textures, face_vertices: torch.Tensor, settings: RasterSettings, dims: dict) -> None:
    checks.check_tensor(textures, "textures")
    checks.check_float(textures, "textures")
    if textures.dtype != face_vertices.dtype:
        raise TypeError(f"textures: dtype {textures.dtype} differs from face_vertices' {face_vertices.dtype}")
    if settings.texture_type == "surface":
        checks.check_shape(textures, "textures (texture_type='surface')", ("B", "F", "R*R", 3), dims)
        checks.texels_per_side(textures.shape[2], "textures (texture_type='surface')")
    else:
        checks.check_shape(textures, "textures (texture_type='vertex')", ("B", "F", 3, 3), dims)
    checks.check_same_device(face_vertices=face_vertices, textures=textures)
    checks.check_finite(textures, "textures")


def _backend(renderer: str | Backend | Renderer, tensor: torch.Tensor) -> Renderer:
    backend = _lookup(renderer, device=tensor.device)
    if tensor.dtype == torch.float64 and not backend.supports_float64:
        raise TypeError(f"renderer {backend.name!r} does not support float64 inputs; pass float32")
    return backend


def rasterize(
    face_vertices: torch.Tensor,
    textures: torch.Tensor | None,
    settings: RasterSettings | None = None,
    renderer: str | Backend | Renderer = "torch",
    **overrides,
) -> torch.Tensor:
    """Soft-rasterize a batch of meshes into RGBA images, as ``../shared/spec/soft-rasterizer.md`` defines.

    Args:
        face_vertices: (B, F, 3, 3) float32/float64; ``face_vertices[b, f, k] = (x, y, z)`` of corner k,
            x, y in NDC, z the camera depth (larger is farther).
        textures: (B, F, R*R, 3) for ``texture_type="surface"`` or (B, F, 3, 3) for "vertex"; same
            dtype and device. ``None`` with ``channels="alpha"`` (required otherwise; a tensor
            there raises ``ValueError``: alpha uses no texture).
        settings: a :class:`RasterSettings`; keyword ``overrides`` replace its fields.
        renderer: backend name ("torch", "warp", "drjit"), a handle from ``renderers.get`` or a
            Renderer instance.

    Returns:
        rgba (B, 4, H, W), same dtype and device, differentiable w.r.t. both inputs. Concretely,
        ``rgba[b, :3, r, c]`` is the colour and ``rgba[b, 3, r, c]`` the coverage at the centre of
        pixel (r, c), row 0 at the top. With ``channels="alpha"``: alpha (B, 1, H, W),
        ``alpha[b, 0, r, c]`` equal to that coverage, differentiable w.r.t. face_vertices.
    """
    settings = _settings(settings, overrides)
    dims = validate_face_vertices(face_vertices, settings)
    if settings.alpha_only:
        if textures is not None:
            raise ValueError(
                "textures: RasterSettings.channels='alpha' computes coverage only and uses no textures; "
                "pass textures=None (or channels='rgba' for colour)"
            )
    elif textures is None:
        raise ValueError("textures: required with RasterSettings.channels='rgba'; pass channels='alpha' for alpha only")
    else:
        validate_textures(textures, face_vertices, settings, dims)
    backend = _backend(renderer, face_vertices)
    return backend.rasterize(face_vertices, textures, settings)


def zbuffer(
    face_vertices: torch.Tensor,
    settings: RasterSettings | None = None,
    renderer: str | Backend | Renderer = "torch",
    **overrides,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Hard z-buffer: the nearest face whose triangle contains each pixel centre.

    Args:
        face_vertices: (B, F, 3, 3) as for :func:`rasterize`.

    Returns:
        depth (B, H, W) of the face's dtype and face index (B, H, W) int64 in [0, F), both -1 where
        no face wins (no face, or all behind near/far or back-facing when not double-sided). No
        gradient flows through either. Ties go to the lowest face index.
    """
    settings = _settings(settings, overrides)
    if settings.alpha_only:  # the z-buffer needs depth: the channels setting is not about it
        settings = settings.replace(channels="rgba")
    validate_face_vertices(face_vertices, settings)
    backend = _backend(renderer, face_vertices)
    with torch.no_grad():
        depth, index = backend.zbuffer(face_vertices.detach(), settings)
    return depth, index
