"""``MeshRenderer``: meshes + a camera -> images, on any backend, as one ``torch.nn.Module``.

The model-facing wrapper of the protocol: it projects ``verts`` with a camera (anything with
:class:`renderers.cameras.Camera`'s ``transform``), gathers per-face data and calls the public
``renderers.rasterize`` / ``renderers.zbuffer`` (which validate the face data once more and
dispatch by name), so it runs unchanged on every backend.

Precision: computation is float32 or float64. Autocast is off inside every call, and float16 /
bfloat16 inputs (verts, textures, the camera's tensors: what a network under autocast produces)
are cast to float32, so the outputs are float32 and gradients flow back to the half-precision
inputs through the casts. After that cast every floating input must share one dtype: float64
verts with a float32 camera raise ``TypeError`` naming both.

Faces are checked once per faces tensor (int64, shape (F, 3), indices in [0, V)); a call with
the same tensor, unmodified, skips the check (and its device sync).
"""

from __future__ import annotations

import weakref

import torch

from . import checks
from .api import rasterize, zbuffer
from .registry import get
from .settings import RasterSettings

HALF_DTYPES = (torch.float16, torch.bfloat16)


def _full_precision(x: torch.Tensor) -> torch.Tensor:
    return x.float() if x.dtype in HALF_DTYPES else x


def _no_autocast(x) -> torch.autocast:
    """Autocast disabled for the device type of ``x`` (a tensor; "cpu" otherwise, the check follows)."""
    return torch.autocast(x.device.type if isinstance(x, torch.Tensor) else "cpu", enabled=False)


class MeshRenderer(torch.nn.Module):
    """Soft rasterization of a batch of meshes seen by a batch of cameras.

    Args:
        settings: :class:`RasterSettings` (image size, sigma, gamma, modes, ``texture_type`` of the
            textures that :meth:`forward` takes); keyword ``overrides`` replace its fields.
        renderer: backend name ("torch", "warp", "drjit"); checked now (unknown or unavailable:
            ``BackendUnavailableError`` listing the available ones).

    Batches: verts (B, V, 3) and a camera of batch C give images of batch N = max(B, C); B and C
    must be equal or one of them 1 (one camera for a batch of meshes, or one mesh for many views).
    Textures of batch 1 broadcast to N too.
    """

    def __init__(self, settings: RasterSettings | None = None, renderer: str = "torch", **overrides):
        super().__init__()
        if settings is None:
            settings = RasterSettings(**overrides)
        elif not isinstance(settings, RasterSettings):
            raise TypeError(f"settings: expected RasterSettings, got {type(settings).__name__}")
        elif overrides:
            settings = settings.replace(**overrides)
        if not isinstance(renderer, str):
            raise TypeError(f"renderer: expected a backend name (str), got {type(renderer).__name__}")
        get(renderer)  # fail early, with the list of available backends
        self.settings = settings
        self.renderer = renderer
        # silhouettes need alpha only (spec steps 1-4): every backend's alpha-only path
        self._silhouette_settings = settings.replace(channels="alpha")
        self._faces_ok: tuple | None = None

    def extra_repr(self) -> str:
        s = self.settings
        return f"renderer={self.renderer!r}, image_size={s.image_size}, sigma={s.sigma:g}, gamma={s.gamma:g}"

    # ------------------------------------------------------------------------------------------
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_faces_ok"] = None  # a weak reference does not pickle; the next call checks again
        return state

    def _check_faces(self, faces, num_vertices: int, device: torch.device) -> None:
        checks.check_tensor(faces, "faces")
        # the same tensor object (held weakly), unmodified (version counter), over the same storage
        key = (faces._version, faces.data_ptr(), tuple(faces.shape), faces.device, faces.dtype, num_vertices)
        if self._faces_ok is not None and self._faces_ok[0]() is faces and self._faces_ok[1] == key:
            return
        if faces.dtype != torch.int64:
            raise TypeError(f"faces: expected dtype int64, got {faces.dtype}; pass faces.long()")
        checks.check_shape(faces, "faces", ("F", 3))
        if faces.shape[0] < 1:
            raise ValueError("faces: F = 0, an empty mesh cannot be rendered")
        if faces.device != device:
            raise ValueError(f"faces on {faces.device} but verts on {device}; move them to one device")
        checks.check_index(faces, "faces", num_vertices, "V")
        self._faces_ok = (weakref.ref(faces), key)

    def _face_vertices(self, verts, faces, camera) -> torch.Tensor:
        """verts (B, V, 3), faces (F, 3), camera of batch C -> (N, F, 3, 3) NDC x, y and depth."""
        checks.check_tensor(verts, "verts")
        if not verts.dtype.is_floating_point:
            raise TypeError(f"verts: expected a floating-point tensor, got {verts.dtype}")
        checks.check_shape(verts, "verts", ("B", "V", 3))
        self._check_faces(faces, verts.shape[1], verts.device)
        if not callable(getattr(camera, "transform", None)):
            raise TypeError(f"camera: expected a camera with transform(points), got {type(camera).__name__}")
        if getattr(camera, "dtype", None) in HALF_DTYPES:
            camera = camera.to(torch.float32)
        verts = _full_precision(verts)
        cam_dtype = getattr(camera, "dtype", verts.dtype)
        if cam_dtype != verts.dtype:
            raise TypeError(
                f"verts: dtype {verts.dtype} differs from the camera's {cam_dtype}; convert one of them "
                "(verts.to(dtype) or camera.to(dtype))"
            )
        return camera.transform(verts)[:, faces]

    def _textures(self, textures, n: int, faces: torch.Tensor, num_vertices: int, dtype: torch.dtype) -> torch.Tensor:
        """Per-vertex colours (B, V, 3) or per-face textures (B, F, T, 3), B in (1, n) -> (n, F, T, 3)."""
        f = faces.shape[0]
        checks.check_tensor(textures, "textures")
        if not textures.dtype.is_floating_point:
            raise TypeError(f"textures: expected a floating-point tensor, got {textures.dtype}")
        textures = _full_precision(textures)
        if textures.dtype != dtype:
            raise TypeError(f"textures: dtype {textures.dtype} differs from verts' {dtype}; use one dtype")
        if textures.dim() == 3:
            if self.settings.texture_type != "vertex":
                raise ValueError(
                    f"textures: per-vertex colours {tuple(textures.shape)} need texture_type='vertex' "
                    f"(settings have {self.settings.texture_type!r}); pass (B, F, R*R, 3) surface textures"
                )
            checks.check_shape(textures, "textures (per-vertex colours)", ("B", "V", 3), {"V": num_vertices})
            textures = textures[:, faces]
        elif textures.dim() != 4:
            raise ValueError(
                f"textures: expected per-vertex colours (B, V, 3) or per-face textures (B, F, T, 3), "
                f"got shape {tuple(textures.shape)}"
            )
        if textures.shape[0] not in (1, n):
            raise ValueError(f"textures: batch {textures.shape[0]} does not match the images' batch {n} (or 1)")
        if textures.shape[1] != f:
            raise ValueError(f"textures: expected {f} faces (F) in dimension 1, got shape {tuple(textures.shape)}")
        return textures.expand(n, *textures.shape[1:])

    # ------------------------------------------------------------------------------------------
    def forward(self, verts: torch.Tensor, faces: torch.Tensor, textures: torch.Tensor, camera) -> torch.Tensor:
        """Render RGBA images.

        Args:
            verts: (B, V, 3) world-space vertices, float (float16 / bfloat16 are cast to float32).
            faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside, shared by the batch.
            textures: with ``texture_type="vertex"``, per-vertex colours (B, V, 3) or per-corner
                colours (B, F, 3, 3); with "surface", (B, F, R*R, 3) texels
                (``renderers.textures.uv_to_surface_textures``). Batch B or 1.
            camera: a camera of batch C (``renderers.cameras``), same dtype and device as verts.

        Returns:
            rgba (N, 4, H, W), N = max(B, C), differentiable w.r.t. verts, textures and the
            camera's tensors. Concretely, ``rgba[n, :3, r, c]`` is the colour and
            ``rgba[n, 3, r, c]`` the soft coverage at the centre of pixel (r, c), row 0 at the top.
        """
        with _no_autocast(verts):
            fv = self._face_vertices(verts, faces, camera)
            tex = self._textures(textures, fv.shape[0], faces, verts.shape[1], fv.dtype)
            return rasterize(fv, tex, self.settings, renderer=self.renderer)

    def silhouette(self, verts: torch.Tensor, faces: torch.Tensor, camera) -> torch.Tensor:
        """Soft silhouettes: the alpha channel of :meth:`forward`, needing no textures.

        Args: verts (B, V, 3), faces (F, 3) int64, camera of batch C, as for :meth:`forward`.

        Returns:
            (N, H, W), N = max(B, C), differentiable w.r.t. verts and the camera. Concretely,
            ``out[n, r, c] == forward(verts, faces, textures, camera)[n, 3, r, c]`` for any textures
            (alpha depends on no texture or RGB mode).

        It renders with the settings' ``channels="alpha"`` (``renderers.RasterSettings``): every
        backend computes the coverage alone, with no depth, colour, softmax or RGB backward. The
        torch and warp backends give bit for bit the alpha and alpha gradients of :meth:`forward`;
        drjit the same to float rounding (its sums use atomics).
        """
        with _no_autocast(verts):
            fv = self._face_vertices(verts, faces, camera)
            return rasterize(fv, None, self._silhouette_settings, renderer=self.renderer)[:, 0]

    def zbuffer(self, verts: torch.Tensor, faces: torch.Tensor, camera) -> tuple[torch.Tensor, torch.Tensor]:
        """Hard z-buffer of the meshes (``renderers.zbuffer``), no gradient.

        Args: verts (B, V, 3), faces (F, 3) int64, camera of batch C, as for :meth:`forward`.

        Returns:
            depth (N, H, W) float (the camera depth of the nearest face containing the pixel
            centre) and face index (N, H, W) int64 in [0, F), both -1 where no face wins (settings'
            near/far and ``double_sided`` apply).
        """
        with _no_autocast(verts):
            fv = self._face_vertices(verts, faces, camera)
            return zbuffer(fv, self.settings, renderer=self.renderer)
