"""renderers: one differentiable soft-rasterizer protocol, three backends (torch, warp, drjit).

Quick use::

    import renderers
    s = renderers.RasterSettings(image_size=128, sigma=1e-4, texture_type="vertex")
    fv = renderers.face_vertices(camera.transform(verts), faces)      # (B, F, 3, 3)
    rgba = renderers.rasterize(fv, textures, s, renderer="torch")      # (B, 4, H, W)

The forward function is written down in ``shared/spec/soft-rasterizer.md``.
"""

from . import backends as _backends  # noqa: F401  (registers every backend)
from . import cameras, shading, textures
from .api import rasterize, zbuffer
from .mesh import face_vertices, vertex_colors_to_face_textures
from .registry import BackendUnavailableError, Renderer, available, get, known, register
from .settings import RasterSettings

__all__ = [
    "RasterSettings",
    "Renderer",
    "BackendUnavailableError",
    "rasterize",
    "zbuffer",
    "available",
    "get",
    "known",
    "register",
    "face_vertices",
    "vertex_colors_to_face_textures",
    "cameras",
    "textures",
    "shading",
]
