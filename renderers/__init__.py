"""renderers: one differentiable soft-rasterizer protocol, three backends (torch, warp, drjit).

Quick use::

    import renderers
    s = renderers.RasterSettings(image_size=128, sigma=1e-4, texture_type="vertex")
    fv = renderers.face_vertices(camera.transform(verts), faces)      # (B, F, 3, 3)
    rgba = renderers.rasterize(fv, textures, s, renderer="torch")      # (B, 4, H, W)

or, for a model, one module that projects, gathers and renders::

    mr = renderers.MeshRenderer(s, renderer="warp")
    cam = renderers.WeakPerspectiveCamera.from_vector(head_output)     # (B, 7)
    rgba = mr(verts, faces, vertex_colours, cam)                       # (B, 4, H, W)
    sil = mr.silhouette(verts, faces, cam)                             # (B, H, W)
    values = renderers.sample_at_ndc(image, points_ndc)                 # (B, N, C)

The forward function is written down in ``shared/spec/soft-rasterizer.md``.
"""

from . import backends as _backends  # noqa: F401  (registers every backend)
from . import cameras, sampling, shading, textures
from .api import rasterize, zbuffer
from .cameras import Camera, PerspectiveCamera, WeakPerspectiveCamera, mirror_keypoints, mirror_mesh, project_points
from .mesh import face_vertices, vertex_colors_to_face_textures
from .registry import Backend, BackendSettingError, BackendUnavailableError, Renderer, available, get, known, register
from .render import MeshRenderer
from .sampling import ndc_to_grid, ndc_to_pixel, pixel_to_ndc, sample_at_ndc
from .settings import RasterSettings

__all__ = [
    "RasterSettings",
    "Renderer",
    "Backend",
    "BackendSettingError",
    "BackendUnavailableError",
    "MeshRenderer",
    "Camera",
    "WeakPerspectiveCamera",
    "PerspectiveCamera",
    "project_points",
    "mirror_mesh",
    "mirror_keypoints",
    "sample_at_ndc",
    "ndc_to_grid",
    "ndc_to_pixel",
    "pixel_to_ndc",
    "rasterize",
    "zbuffer",
    "available",
    "get",
    "known",
    "register",
    "face_vertices",
    "vertex_colors_to_face_textures",
    "cameras",
    "sampling",
    "textures",
    "shading",
]
