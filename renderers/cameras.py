"""Cameras: 3-D points -> the rasterizer's (x, y) NDC and depth z, never mirrored.

Two cameras, both plain functions of tensors (batched, differentiable, float32 or float64) with
thin frozen dataclass wrappers that share one small protocol (:class:`Camera`):
``transform(points)``, ``len(camera)``, ``camera.to(...)``, ``camera[index]``, ``dtype``, ``device``.

- Weak perspective (the reconstruction model's camera): rotate by a unit quaternion
  q = (w, x, y, z) (real part first), scale and shift in the image plane.
  Camera frame: x right, y up, the camera looks along -z (OpenGL). For q = identity the
  camera looks at the object's +z side with +y up. With X = R(q) P:

      x_ndc = s X_x + t_x,   y_ndc = s X_y + t_y,   depth = z_offset - X_z.

  Depth is not scaled and grows away from the viewer, so ``z_offset`` is the depth of the
  object's origin and a mesh of radius r spans ``z_offset +- r`` whatever the scale.
  CMR (Kanazawa et al. 2018, ``orthographic_proj_withz``, the camera the reconstruction paper
  inherits) uses the same (scale, t_x, t_y, quaternion real-first) vector but
  ``proj = s X_rot``, ``xy = proj_xy + t``, ``z = s X_rot_z + offset_z``: its depth is scaled by
  s and grows with +z, and its depth offset is added after scaling (the image conventions are
  then its renderer's: NMR / SoftRas, whose mirrored x the spec describes). Ours is unscaled and
  grows with -z, so the image is not mirrored and near/far bound a depth that does not change
  when the network changes the scale. Same vector and the same x, y formulas; depth differs.
  :meth:`WeakPerspectiveCamera.from_vector` reads CMR's (B, 7) layout.
- Pinhole perspective from intrinsics K (pixels, OpenCV: u right, v down, pixel centre of
  column c at u = c) and extrinsics R, t (world -> camera, OpenCV frame: x right, y down,
  z forward). ``X = R P + t``, ``u = fx X_x / X_z + k01 X_y / X_z + cx``, ``v = fy X_y / X_z + cy``,
  then ``x_ndc = (2u + 1 - W) / s``, ``y_ndc = (H - 1 - 2v) / s`` (s = min(H, W),
  :func:`renderers.sampling.pixel_to_ndc`), ``depth = X_z``.

Both keep the image unmirrored: an outward CCW mesh shows its visible faces CCW in (x, y)
(tested on trimesh's icosphere).

Batches: a camera of batch C and points of batch B give a batch of max(B, C) when B == C or
one of them is 1 (a single camera broadcasts over a batch of meshes; one mesh is seen by a
batch of cameras). Points and camera must share dtype and device (``TypeError`` / ``ValueError``
naming both otherwise).

Flip augmentation: ``camera.mirror()`` is the camera whose image of :func:`mirror_mesh` (M) is
the horizontal flip of ``camera``'s image of M; :func:`mirror_keypoints` maps the keypoints
alongside, given the category's left/right permutation (``vmr.data.keypoints.flip_permutation``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch

from . import checks
from .sampling import image_hw, ndc_to_pixel, pixel_to_ndc


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """q (..., 4) real part first (normalized here) -> rotation matrices (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def matrix_to_quaternion(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4), real part first, w >= 0."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    cand = torch.stack(
        (
            torch.stack((1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                         m[..., 1, 0] - m[..., 0, 1]), -1),
            torch.stack((m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 1, 0] + m[..., 0, 1],
                         m[..., 0, 2] + m[..., 2, 0]), -1),
            torch.stack((m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], 1 - m00 + m11 - m22,
                         m[..., 2, 1] + m[..., 1, 2]), -1),
            torch.stack((m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2],
                         1 - m00 - m11 + m22), -1),
        ),
        dim=-2,
    )  # fmt: skip
    diag = torch.stack((1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), -1)
    best = diag.argmax(-1, keepdim=True)
    q = cand.gather(-2, best.unsqueeze(-1).expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_quaternion(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """axis (..., 3), angle (...) radians -> quaternion (..., 4), real part first."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    half = angle.unsqueeze(-1) / 2
    return torch.cat((torch.cos(half), torch.sin(half) * axis), dim=-1)


def view_quaternion(azimuth: torch.Tensor, elevation: torch.Tensor) -> torch.Tensor:
    """Weak-perspective rotation that shows the object from azimuth/elevation (radians).

    azimuth (N,) turns about +y (0 looks at the +z side), elevation (N,) raises the viewer.
    Returns (N, 4), real part first.
    """
    y = torch.zeros(*azimuth.shape, 3, dtype=azimuth.dtype, device=azimuth.device)
    y[..., 1] = 1
    x = torch.zeros_like(y)
    x[..., 0] = 1
    q_az = axis_angle_to_quaternion(y, -azimuth)
    q_el = axis_angle_to_quaternion(x, elevation)
    return quaternion_multiply(q_el, q_az)


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) quaternions, real part first (rotate by b, then a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


# ---------------------------------------------------------------------------------------------
# input checks shared by the projection functions


def _check_param(x, name: str, pattern: tuple, dims: dict) -> None:
    """A camera parameter: a floating-point tensor of shape ``pattern`` (names bound in ``dims``)."""
    checks.check_tensor(x, name)
    if not x.dtype.is_floating_point:
        raise TypeError(f"{name}: expected a floating-point tensor, got {x.dtype}")
    checks.check_shape(x, name, pattern, dims)


def _check_points(points, params: dict[str, torch.Tensor]) -> int:
    """points (B, N, 3) of the dtype and device of every camera parameter in ``params`` (all of batch
    C); returns the common batch max(B, C), which needs B == C or one of them 1."""
    checks.check_tensor(points, "points")
    if not points.dtype.is_floating_point:
        raise TypeError(f"points: expected a floating-point tensor, got {points.dtype}")
    checks.check_shape(points, "points", ("B", "N", 3))
    for name, p in params.items():
        if p.dtype != points.dtype:
            raise TypeError(
                f"points: dtype {points.dtype} differs from the camera's {name} ({p.dtype}); "
                "convert one of them (points.to(dtype) or camera.to(dtype))"
            )
        if p.device != points.device:
            raise ValueError(f"points on {points.device} but the camera's {name} on {p.device}; move them to one device")
    b = points.shape[0]
    c = next(iter(params.values())).shape[0]
    if b != c and 1 not in (b, c):
        raise ValueError(
            f"points: batch {b} does not match the camera's batch {c}; they must be equal or one of them 1"
        )
    return max(b, c)


# ---------------------------------------------------------------------------------------------
# projections (plain functions of tensors)


def weak_perspective(
    points: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor, quaternion: torch.Tensor,
    z_offset: float = 10.0,
) -> torch.Tensor:  # fmt: skip
    """Weak-perspective projection (the module docstring states the convention and CMR's).

    Args:
        points: (B, N, 3) world points.
        scale: (C,) or (C, 1) image-plane scale s (NDC per world unit).
        translation: (C, 2) NDC shift (t_x, t_y).
        quaternion: (C, 4) rotation, real part first (normalized here).
        z_offset: depth of the rotated origin; keep ``z_offset +- radius`` inside [near, far]
            (the default 10 suits meshes of radius < 9 with near = 1, far = 100).
        B and C must be equal or one of them 1; all of one dtype and device.

    Returns:
        (max(B, C), N, 3). Concretely, with X = R(q[c]) points[b, n]:
        ``out[i, n] = (s[c] X_x + t[c, 0], s[c] X_y + t[c, 1], z_offset - X_z)``, larger depth farther.
    """
    dims: dict = {}
    _check_param(quaternion, "quaternion", ("C", 4), dims)
    _check_param(translation, "translation", ("C", 2), dims)
    checks.check_tensor(scale, "scale")
    _check_param(scale, "scale", ("C",) if scale.dim() == 1 else ("C", 1), dims)
    _check_points(points, {"scale": scale, "translation": translation, "quaternion": quaternion})
    rot = quaternion_to_matrix(quaternion)
    x = points @ rot.transpose(1, 2)
    xy = x[..., :2] * scale.reshape(-1, 1, 1) + translation.unsqueeze(1)
    return torch.cat((xy, z_offset - x[..., 2:]), dim=-1)


def pinhole(points: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Pinhole projection to pixels with OpenCV intrinsics/extrinsics.

    Args:
        points: (B, N, 3) world points.
        K: (C, 3, 3) intrinsics in pixels [[fx, k01, cx], [0, fy, cy], [0, 0, 1]]; the centre of
            pixel column c is u = c (so a centred principal point is cx = (W - 1) / 2).
        R: (C, 3, 3), t: (C, 3) world -> camera (x right, y down, z forward).
        B and C must be equal or one of them 1; all of one dtype and device.

    Returns:
        (max(B, C), N, 3): pixel u (right), v (down) and camera depth z. Concretely, with
        X = R[c] points[b, n] + t[c]: ``out[i, n] = (fx X_x / X_z + k01 X_y / X_z + cx,
        fy X_y / X_z + cy, X_z)``; |X_z| < 1e-12 divides by 1e-12 instead (points at or behind
        the camera keep their z, so the rasterizer skips their faces).
    """
    dims: dict = {}
    _check_param(K, "K", ("C", 3, 3), dims)
    _check_param(R, "R", ("C", 3, 3), dims)
    _check_param(t, "t", ("C", 3), dims)
    _check_points(points, {"K": K, "R": R, "t": t})
    x = points @ R.transpose(1, 2) + t.unsqueeze(1)
    z = x[..., 2]
    z_safe = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    u = K[:, 0:1, 0] * x[..., 0] / z_safe + K[:, 0:1, 1] * x[..., 1] / z_safe + K[:, 0:1, 2]
    v = K[:, 1:2, 1] * x[..., 1] / z_safe + K[:, 1:2, 2]
    return torch.stack((u, v, z), dim=-1)


def perspective(
    points: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """Pinhole projection to the rasterizer's NDC: :func:`pinhole`, then pixels -> NDC.

    Args:
        points: (B, N, 3); K (C, 3, 3), R (C, 3, 3), t (C, 3) as for :func:`pinhole`.
        image_size: (H, W) the intrinsics refer to.

    Returns:
        (max(B, C), N, 3): x, y in NDC (:func:`renderers.sampling.pixel_to_ndc` of (u, v)) and
        depth = camera z.
    """
    uvz = pinhole(points, K, R, t)
    return torch.cat((pixel_to_ndc(uvz[..., :2], image_size), uvz[..., 2:]), dim=-1)


def _batch_of(name: str, x: torch.Tensor, b: int) -> torch.Tensor:
    """(1, 3) or (b, 3) -> (b, 3)."""
    if x.shape[0] not in (1, b):
        raise ValueError(f"look_at: {name} has batch {x.shape[0]}, expected {b} or 1")
    return x.expand(b, 3)


def look_at(
    eye: torch.Tensor, at: torch.Tensor, up: torch.Tensor | None = None, fallback_up: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV extrinsics of cameras at ``eye`` looking at ``at`` with world ``up``.

    Args:
        eye: (B, 3) camera positions (an unbatched (3,) eye is an error: pass ``eye[None]``).
        at: (B, 3) or (1, 3) points looked at; up: (B, 3) or (1, 3), default +y.
        fallback_up: (B, 3) or (1, 3) used instead of ``up`` for the cameras whose viewing
            direction is parallel to ``up``; None (default) raises ``ValueError`` there.
        All of one floating dtype and device.

    Returns:
        R (B, 3, 3) with rows (right, down, forward), t (B, 3): world -> camera, x right, y down,
        z forward. Concretely, ``R[b] @ eye[b] + t[b] = 0`` and ``R[b] @ (at[b] - eye[b])`` is along +z.
    """
    named = {"eye": eye, "at": at}
    if up is not None:
        named["up"] = up
    if fallback_up is not None:
        named["fallback_up"] = fallback_up
    for name, x in named.items():
        checks.check_tensor(x, name)
        if not x.dtype.is_floating_point:
            raise TypeError(f"look_at: {name} must be a floating-point tensor, got {x.dtype}")
        if x.dim() != 2 or x.shape[1] != 3:
            hint = f" (an unbatched {name}: pass {name}[None])" if tuple(x.shape) == (3,) else ""
            raise ValueError(f"look_at: {name} must have shape (B, 3), got {tuple(x.shape)}{hint}")
        if x.dtype != eye.dtype:
            raise TypeError(f"look_at: {name} has dtype {x.dtype} but eye has {eye.dtype}; use one dtype")
    checks.check_same_device(**named)
    b = eye.shape[0]
    at = _batch_of("at", at, b)
    if up is None:
        up = torch.zeros_like(eye)
        up[:, 1] = 1
    up = _batch_of("up", up, b)
    fwd = at - eye
    fwd = fwd / fwd.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    right = torch.cross(fwd, up, dim=-1)
    parallel = right.norm(dim=-1) < 1e-8
    if bool(parallel.any()):
        if fallback_up is None:
            raise ValueError("look_at: 'up' is parallel to the viewing direction for at least one camera")
        other = torch.cross(fwd, _batch_of("fallback_up", fallback_up, b), dim=-1)
        right = torch.where(parallel.unsqueeze(-1), other, right)
    right = right / right.norm(dim=-1, keepdim=True)
    down = torch.cross(fwd, right, dim=-1)
    rot = torch.stack((right, down, fwd), dim=1)
    t = -(rot @ eye.unsqueeze(-1)).squeeze(-1)
    return rot, t


def intrinsics_from_fov(fov_degrees: float, image_size: tuple[int, int], batch: int = 1, dtype=torch.float32,
                        device=None) -> torch.Tensor:  # fmt: skip
    """K (batch, 3, 3) of a centred pinhole whose field of view spans the shorter image side.

    Concretely, f = min(H, W) / (2 tan(fov / 2)), K = [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]].
    """
    h, w = image_size
    f = 0.5 * min(h, w) / math.tan(math.radians(fov_degrees) / 2)
    K = torch.tensor([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype, device=device)
    return K.expand(batch, 3, 3).clone()


def orbit_eyes(n: int, distance: float, elevation_degrees: float = 20.0, dtype=torch.float32, device=None):
    """(n, 3) camera positions evenly spaced in azimuth around the origin at one elevation."""
    az = torch.arange(n, dtype=dtype, device=device) * (2 * math.pi / n)
    el = torch.full_like(az, math.radians(elevation_degrees))
    return distance * torch.stack((torch.cos(el) * torch.sin(az), torch.sin(el), torch.cos(el) * torch.cos(az)), -1)


# ---------------------------------------------------------------------------------------------
# camera objects


@runtime_checkable
class Camera(Protocol):
    """What :class:`renderers.render.MeshRenderer` and :func:`project_points` need of a camera.

    ``transform(points (B, N, 3)) -> (max(B, C), N, 3)`` NDC x, y and depth; ``len(camera)`` is
    its batch C; ``camera.to(...)`` takes ``torch.Tensor.to``'s arguments; ``camera[index]``
    selects cameras along the batch (an int keeps a batch of 1); ``dtype`` and ``device`` are
    those of its tensors. A camera may have ``image_size`` (H, W).
    """

    def transform(self, points: torch.Tensor) -> torch.Tensor: ...

    def __len__(self) -> int: ...

    def to(self, *args, **kwargs) -> Camera: ...

    def __getitem__(self, index) -> Camera: ...

    @property
    def dtype(self) -> torch.dtype: ...

    @property
    def device(self) -> torch.device: ...


# x -> -x in world or camera space; conjugating a rotation with it, D R D, flips these entries
_MIRROR_DIAG = (-1.0, 1.0, 1.0)
_MIRROR_CONJUGATE = ((1.0, -1.0, -1.0), (-1.0, 1.0, 1.0), (-1.0, 1.0, 1.0))


class _TensorFields:
    """The protocol's batch plumbing for a frozen dataclass whose ``_TENSORS`` fields are (C, ...)
    tensors of one floating dtype and device (checked by :meth:`_validate`)."""

    _TENSORS: tuple[str, ...] = ()

    def _validate(self, patterns: dict[str, tuple]) -> None:
        dims: dict = {}
        cls = type(self).__name__
        first = self._TENSORS[0]
        for name, pattern in patterns.items():
            x = getattr(self, name)
            _check_param(x, f"{cls}.{name}", pattern, dims)
            ref = getattr(self, first)
            if x.dtype != ref.dtype:
                raise TypeError(f"{cls}.{name}: dtype {x.dtype} differs from {cls}.{first}'s {ref.dtype}")
            if x.device != ref.device:
                raise ValueError(f"{cls}.{name} on {x.device} but {cls}.{first} on {ref.device}")
        if dims["C"] < 1:
            raise ValueError(f"{cls}: a camera batch needs at least one camera (C = 0)")

    def __len__(self) -> int:
        return getattr(self, self._TENSORS[0]).shape[0]

    @property
    def dtype(self) -> torch.dtype:
        return getattr(self, self._TENSORS[0]).dtype

    @property
    def device(self) -> torch.device:
        return getattr(self, self._TENSORS[0]).device

    def to(self, *args, **kwargs):
        """The same cameras with every tensor moved / converted by ``torch.Tensor.to(*args, **kwargs)``."""
        return dataclasses.replace(self, **{n: getattr(self, n).to(*args, **kwargs) for n in self._TENSORS})

    def __getitem__(self, index):
        """Cameras ``index`` of the batch: an int (kept as a batch of 1), a slice, or an index tensor / list."""
        if isinstance(index, int) and not isinstance(index, bool):
            n = len(self)
            if not -n <= index < n:
                raise IndexError(f"camera index {index} out of range for a batch of {n}")
            index = slice(index % n, index % n + 1)
        return dataclasses.replace(self, **{n: getattr(self, n)[index] for n in self._TENSORS})


@dataclass(frozen=True)
class WeakPerspectiveCamera(_TensorFields):
    """Batched weak-perspective camera: scale (C,), translation (C, 2), quaternion (C, 4) real part
    first, and the depth ``z_offset`` of the rotated origin (the module docstring has the formulas
    and how they differ from CMR's). A scale of shape (C, 1) is stored as (C,)."""

    scale: torch.Tensor
    translation: torch.Tensor
    quaternion: torch.Tensor
    z_offset: float = 10.0

    _TENSORS = ("scale", "translation", "quaternion")

    def __post_init__(self):
        checks.check_tensor(self.scale, "WeakPerspectiveCamera.scale")
        if self.scale.dim() == 2 and self.scale.shape[1] == 1:
            object.__setattr__(self, "scale", self.scale.reshape(-1))
        self._validate({"scale": ("C",), "translation": ("C", 2), "quaternion": ("C", 4)})
        z = self.z_offset
        if isinstance(z, bool) or not isinstance(z, (int, float)) or not math.isfinite(z):
            raise ValueError(f"WeakPerspectiveCamera.z_offset={z!r}: expected a finite number")
        object.__setattr__(self, "z_offset", float(z))

    def transform(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) -> (max(B, C), N, 3) NDC x, y and depth (:func:`weak_perspective`)."""
        return weak_perspective(points, self.scale, self.translation, self.quaternion, self.z_offset)

    @classmethod
    def from_vector(cls, cam: torch.Tensor, z_offset: float = 10.0) -> WeakPerspectiveCamera:
        """A network head's camera: cam (C, 7) = (scale, t_x, t_y, q_w, q_x, q_y, q_z), CMR's layout.

        Concretely, ``scale = cam[:, 0]``, ``translation = cam[:, 1:3]``, ``quaternion = cam[:, 3:7]``
        (views of ``cam``, so gradients reach the head; the quaternion is normalized when used,
        the scale is used as given). Inverse: :meth:`to_vector`.
        """
        checks.check_tensor(cam, "cam")
        checks.check_shape(cam, "cam", ("C", 7))
        return cls(cam[:, 0], cam[:, 1:3], cam[:, 3:7], z_offset)

    def to_vector(self) -> torch.Tensor:
        """(C, 7) = (scale, t_x, t_y, q_w, q_x, q_y, q_z), the layout :meth:`from_vector` reads."""
        return torch.cat((self.scale.unsqueeze(-1), self.translation, self.quaternion), dim=-1)

    def mirror(self) -> WeakPerspectiveCamera:
        """The camera for the horizontally flipped image: scale s, translation (-t_x, t_y), quaternion
        (w, x, -y, -z), i.e. rotation D R D with D = diag(-1, 1, 1).

        Concretely, ``cam.mirror().transform(mirror_mesh(v, f)[0])`` equals ``cam.transform(v)``
        with x negated (bit for bit), so rendering :func:`mirror_mesh` (M) with ``cam.mirror()``
        gives the horizontal flip of rendering M with ``cam``; equivalently, rendering M with
        ``cam.mirror()`` flips the render of ``mirror_mesh(M)`` with ``cam``. An involution.
        """
        sign_t = self.translation.new_tensor((-1.0, 1.0))
        sign_q = self.quaternion.new_tensor((1.0, 1.0, -1.0, -1.0))
        return dataclasses.replace(self, translation=self.translation * sign_t, quaternion=self.quaternion * sign_q)

    @classmethod
    def from_opencv(cls, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, image_size, centre: torch.Tensor,
                    z_offset: float = 10.0) -> WeakPerspectiveCamera:  # fmt: skip
        """The weak-perspective camera that best matches a pinhole camera near ``centre``.

        Linearised at the camera depth z0 = (R centre + t)_z (use float64), for an (H, W) image,
        s_img = min(H, W), f = fx = fy (checked), no skew:

            scale = 2 f / (s_img z0)
            t_x = (2 f t_x / z0 + 2 c_x + 1 - W) / s_img
            t_y = (H - 1 - 2 c_y - 2 f t_y / z0) / s_img
            quaternion = that of diag(1, -1, -1) R   (OpenCV camera frame -> x right, y up, looking along -z)

        so that x, y agree with :func:`perspective` to first order around ``centre``. Depth is
        ``z_offset + (R P)_z``: the camera's depth shifted by ``z_offset - t_z``.

        Args:
            K: (C, 3, 3), R: (C, 3, 3), t: (C, 3) as for :func:`pinhole`; image_size: S or (H, W);
            centre: (C, 3) world points (the object's centre); all of one dtype and device.
        """
        dims: dict = {}
        for name, x, pattern in (("K", K, ("C", 3, 3)), ("R", R, ("C", 3, 3)), ("t", t, ("C", 3)),
                                 ("centre", centre, ("C", 3))):  # fmt: skip
            _check_param(x, name, pattern, dims)
        h, w = image_hw(image_size)
        s_img = min(h, w)
        f, fy = K[:, 0, 0], K[:, 1, 1]
        if bool(((f - fy).abs() > 1e-6 * f.abs()).any()) or bool((K[:, 0, 1] != 0).any()):
            raise ValueError("from_opencv: K must have fx == fy and no skew (K[0, 1] = 0) for a weak-perspective camera")
        cx, cy = K[:, 0, 2], K[:, 1, 2]
        z0 = pinhole(centre.unsqueeze(1), K, R, t)[:, 0, 2]
        scale = 2 * f / (s_img * z0)
        tx = (2 * f * t[:, 0] / z0 + 2 * cx + 1 - w) / s_img
        ty = (h - 1 - 2 * cy - 2 * f * t[:, 1] / z0) / s_img
        flip = R.new_tensor((1.0, -1.0, -1.0)).reshape(1, 3, 1)
        return cls(scale, torch.stack((tx, ty), dim=-1), matrix_to_quaternion(flip * R), z_offset)


@dataclass(frozen=True)
class PerspectiveCamera(_TensorFields):
    """Batched pinhole camera: K (C, 3, 3), R (C, 3, 3), t (C, 3) (OpenCV, see :func:`pinhole`), for
    images of ``image_size`` (H, W) (an int S is stored as (S, S))."""

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    image_size: tuple[int, int]

    _TENSORS = ("K", "R", "t")

    def __post_init__(self):
        self._validate({"K": ("C", 3, 3), "R": ("C", 3, 3), "t": ("C", 3)})
        object.__setattr__(self, "image_size", image_hw(self.image_size))

    def transform(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) -> (max(B, C), N, 3) NDC x, y and depth (:func:`perspective`)."""
        return perspective(points, self.K, self.R, self.t, self.image_size)

    def mirror(self) -> PerspectiveCamera:
        """The camera for the horizontally flipped image: R -> D R D, t -> D t (D = diag(-1, 1, 1)),
        cx -> W - 1 - cx, skew k01 -> -k01.

        Concretely, ``cam.mirror().transform(mirror_mesh(v, f)[0])`` equals ``cam.transform(v)``
        with x negated (up to rounding), so rendering :func:`mirror_mesh` (M) with ``cam.mirror()``
        gives the horizontal flip of rendering M with ``cam``. An involution.
        """
        w = self.image_size[1]
        k_sign = self.K.new_tensor(((1.0, -1.0, -1.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0)))
        k_shift = self.K.new_tensor(((0.0, 0.0, w - 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        return dataclasses.replace(
            self, K=self.K * k_sign + k_shift, R=self.R * self.R.new_tensor(_MIRROR_CONJUGATE),
            t=self.t * self.t.new_tensor(_MIRROR_DIAG),
        )  # fmt: skip

    @staticmethod
    def look_at(eye: torch.Tensor, at: torch.Tensor, fov_degrees: float, image_size: tuple[int, int],
                up: torch.Tensor | None = None) -> PerspectiveCamera:  # fmt: skip
        """Cameras at ``eye`` (B, 3) looking at ``at`` (B, 3) (see :func:`look_at`) with a centred
        principal point and ``fov_degrees`` across the shorter side (:func:`intrinsics_from_fov`)."""
        R, t = look_at(eye, at, up)
        K = intrinsics_from_fov(fov_degrees, image_size, eye.shape[0], eye.dtype, eye.device)
        return PerspectiveCamera(K, R, t, tuple(image_size))


# ---------------------------------------------------------------------------------------------
# flip augmentation and keypoints


def mirror_mesh(verts: torch.Tensor, faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mesh mirrored through the plane x = 0: verts (..., V, 3) -> x negated; faces (F, 3) -> the
    winding reversed (corners 0, 2, 1), so that outward faces stay counter-clockwise from outside.

    Concretely, ``out_verts[..., v, :] = (-x, y, z)`` and ``out_faces[f] = faces[f, [0, 2, 1]]``.
    """
    checks.check_tensor(verts, "verts")
    checks.check_tensor(faces, "faces")
    if verts.dim() < 2 or verts.shape[-1] != 3:
        raise ValueError(f"verts: expected shape (..., V, 3), got {tuple(verts.shape)}")
    checks.check_shape(faces, "faces", ("F", 3))
    return verts * verts.new_tensor(_MIRROR_DIAG), faces[:, [0, 2, 1]]


def mirror_keypoints(points: torch.Tensor, permutation=None, image_width: int | None = None) -> torch.Tensor:
    """Keypoints of the horizontally flipped image.

    Args:
        points: (..., K, D) with D >= 2: x (or u) first, then y (or v) and any further columns
            (e.g. a visibility flag), which are only permuted.
        permutation: (K,) ints, p[k] = the keypoint of the original that keypoint k of the mirrored
            mesh is (``vmr.data.keypoints.flip_permutation(category)``: left <-> right), or None
            for keypoints without sides.
        image_width: None for NDC x (mirrored as x -> -x), or the width W of pixel coordinates
            (u -> W - 1 - u, pixel centres onto pixel centres).

    Returns:
        (..., K, D). Concretely, ``out[..., k, 0] = -points[..., p[k], 0]`` (NDC) or
        ``W - 1 - points[..., p[k], 0]`` (pixels), and ``out[..., k, 1:] = points[..., p[k], 1:]``.
        With ``camera.mirror()`` and :func:`mirror_mesh`: projecting the keypoints of the mirrored
        mesh with the mirrored camera gives ``mirror_keypoints`` of the original projection.
    """
    checks.check_tensor(points, "points")
    if points.dim() < 2 or points.shape[-1] < 2:
        raise ValueError(f"points: expected shape (..., K, D) with D >= 2, got {tuple(points.shape)}")
    if permutation is not None:
        perm = torch.as_tensor(permutation, device=points.device)
        k = points.shape[-2]
        if perm.dtype.is_floating_point or perm.dtype == torch.bool or tuple(perm.shape) != (k,):
            raise ValueError(f"permutation: expected (K,) = ({k},) integers, got {tuple(perm.shape)} {perm.dtype}")
        if not torch.equal(perm.sort().values, torch.arange(k, device=perm.device, dtype=perm.dtype)):
            raise ValueError(f"permutation: expected a permutation of 0..{k - 1}, got {perm.tolist()}")
        points = points.index_select(-2, perm.long())
    if image_width is None:
        x = -points[..., :1]
    else:
        if isinstance(image_width, bool) or not isinstance(image_width, int) or image_width < 1:
            raise ValueError(f"image_width={image_width!r}: expected a positive int (or None for NDC)")
        x = (image_width - 1) - points[..., :1]
    return torch.cat((x, points[..., 1:]), dim=-1)


def project_points(points: torch.Tensor, camera, image_size=None) -> torch.Tensor:
    """points (B, N, 3) -> (max(B, C), N, 2) pixel coordinates (u right, v down; pixel centre c at u = c).

    ``image_size`` (S or (H, W)) defaults to the camera's own (a :class:`PerspectiveCamera` has one;
    a :class:`WeakPerspectiveCamera` has none, so it is required there); given both, they must agree.
    Concretely, ``out = ndc_to_pixel(camera.transform(points)[..., :2], image_size)``.
    """
    own = getattr(camera, "image_size", None)
    if image_size is None:
        if own is None:
            raise ValueError(
                f"project_points: image_size is required for a {type(camera).__name__}, which has no image size"
            )
        image_size = own
    elif own is not None and image_hw(image_size) != image_hw(own):
        raise ValueError(f"project_points: image_size={image_size!r} differs from the camera's {tuple(own)}")
    return ndc_to_pixel(camera.transform(points)[..., :2], image_size)
