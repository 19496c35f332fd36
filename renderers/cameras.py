"""Cameras: 3-D points -> the rasterizer's (x, y) NDC and depth z, never mirrored.

Two cameras, both plain functions of tensors (batched, differentiable) with thin dataclass
wrappers:

- Weak perspective (the reconstruction model's camera): rotate by a unit quaternion
  q = (w, x, y, z) (real part first), scale and shift in the image plane.
  Camera frame: x right, y up, the camera looks along -z (OpenGL). For q = identity the
  camera looks at the object's +z side with +y up.
  ``x_ndc = s * X_x + t_x``, ``y_ndc = s * X_y + t_y``, ``depth = z_offset - X_z`` with X = R(q) P.
- Pinhole perspective from intrinsics K (pixels, OpenCV: u right, v down, pixel centre of
  column c at u = c) and extrinsics R, t (world -> camera, OpenCV frame: x right, y down,
  z forward). ``X = R P + t``, ``u = fx X_x / X_z + cx``, ``v = fy X_y / X_z + cy``, then
  ``x_ndc = (2u + 1 - W) / s``, ``y_ndc = (H - 1 - 2v) / s`` (s = min(H, W)), ``depth = X_z``.

Both keep the image unmirrored: an outward CCW mesh shows its visible faces CCW in (x, y)
(tested on trimesh's icosphere).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from . import checks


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


def weak_perspective(
    points: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor, quaternion: torch.Tensor,
    z_offset: float = 10.0,
) -> torch.Tensor:  # fmt: skip
    """Weak-perspective projection.

    Args:
        points: (B, N, 3) world points.
        scale: (B,) or (B, 1) image-plane scale s (NDC per world unit).
        translation: (B, 2) NDC shift (t_x, t_y).
        quaternion: (B, 4) rotation, real part first (normalized here).
        z_offset: depth of the rotated origin; keep ``z_offset +- radius`` inside [near, far]
            (the default 10 suits meshes of radius < 9 with near = 1, far = 100).

    Returns:
        (B, N, 3): x, y in NDC and depth ``z_offset - (R p)_z`` (larger is farther).
    """
    checks.check_shape(points, "points", ("B", "N", 3))
    b = points.shape[0]
    scale = scale.reshape(b, 1)
    checks.check_shape(translation, "translation", (b, 2))
    checks.check_shape(quaternion, "quaternion", (b, 4))
    rot = quaternion_to_matrix(quaternion)
    x = points @ rot.transpose(1, 2)
    xy = x[..., :2] * scale.unsqueeze(-1) + translation.unsqueeze(1)
    return torch.cat((xy, z_offset - x[..., 2:]), dim=-1)


def perspective(
    points: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """Pinhole projection with OpenCV intrinsics/extrinsics.

    Args:
        points: (B, N, 3) world points.
        K: (B, 3, 3) intrinsics in pixels [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; the centre of
            pixel column c is u = c (so a centred principal point is cx = (W - 1) / 2).
        R: (B, 3, 3), t: (B, 3) world -> camera (x right, y down, z forward).
        image_size: (H, W) the intrinsics refer to.

    Returns:
        (B, N, 3): x, y in the rasterizer's NDC and depth = camera z. Points at or behind the
        camera (z <= 0) keep their z, so the rasterizer skips their faces.
    """
    checks.check_shape(points, "points", ("B", "N", 3))
    b = points.shape[0]
    checks.check_shape(K, "K", (b, 3, 3))
    checks.check_shape(R, "R", (b, 3, 3))
    checks.check_shape(t, "t", (b, 3))
    h, w = image_size
    s = min(h, w)
    x = points @ R.transpose(1, 2) + t.unsqueeze(1)
    z = x[..., 2]
    z_safe = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    u = K[:, 0:1, 0] * x[..., 0] / z_safe + K[:, 0:1, 1] * x[..., 1] / z_safe + K[:, 0:1, 2]
    v = K[:, 1:2, 1] * x[..., 1] / z_safe + K[:, 1:2, 2]
    return torch.stack(((2 * u + 1 - w) / s, (h - 1 - 2 * v) / s, z), dim=-1)


def look_at(eye: torch.Tensor, at: torch.Tensor, up: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV extrinsics of cameras at ``eye`` (B, 3) looking at ``at`` (B, 3) with world ``up``
    (B, 3; default +y) -> R (B, 3, 3), t (B, 3) world -> camera."""
    if up is None:
        up = torch.zeros_like(eye)
        up[:, 1] = 1
    fwd = at - eye
    fwd = fwd / fwd.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    right = torch.cross(fwd, up, dim=-1)
    if bool((right.norm(dim=-1) < 1e-8).any()):
        raise ValueError("look_at: 'up' is parallel to the viewing direction for at least one camera")
    right = right / right.norm(dim=-1, keepdim=True)
    down = torch.cross(fwd, right, dim=-1)
    rot = torch.stack((right, down, fwd), dim=1)
    t = -(rot @ eye.unsqueeze(-1)).squeeze(-1)
    return rot, t


def intrinsics_from_fov(fov_degrees: float, image_size: tuple[int, int], batch: int = 1, dtype=torch.float32,
                        device=None) -> torch.Tensor:  # fmt: skip
    """K (batch, 3, 3) of a centred pinhole whose field of view spans the shorter image side."""
    h, w = image_size
    f = 0.5 * min(h, w) / math.tan(math.radians(fov_degrees) / 2)
    K = torch.tensor([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype, device=device)
    return K.expand(batch, 3, 3).clone()


def orbit_eyes(n: int, distance: float, elevation_degrees: float = 20.0, dtype=torch.float32, device=None):
    """(n, 3) camera positions evenly spaced in azimuth around the origin at one elevation."""
    az = torch.arange(n, dtype=dtype, device=device) * (2 * math.pi / n)
    el = torch.full_like(az, math.radians(elevation_degrees))
    return distance * torch.stack((torch.cos(el) * torch.sin(az), torch.sin(el), torch.cos(el) * torch.cos(az)), -1)


@dataclass(frozen=True)
class WeakPerspectiveCamera:
    """Batched weak-perspective camera: scale (B,), translation (B, 2), quaternion (B, 4)."""

    scale: torch.Tensor
    translation: torch.Tensor
    quaternion: torch.Tensor
    z_offset: float = 10.0

    def transform(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) -> (B, N, 3) NDC x, y and depth."""
        return weak_perspective(points, self.scale, self.translation, self.quaternion, self.z_offset)


@dataclass(frozen=True)
class PerspectiveCamera:
    """Batched pinhole camera: K (B, 3, 3), R (B, 3, 3), t (B, 3), for images of ``image_size`` (H, W)."""

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    image_size: tuple[int, int]

    def transform(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) -> (B, N, 3) NDC x, y and depth."""
        return perspective(points, self.K, self.R, self.t, self.image_size)

    @staticmethod
    def look_at(eye: torch.Tensor, at: torch.Tensor, fov_degrees: float, image_size: tuple[int, int],
                up: torch.Tensor | None = None) -> PerspectiveCamera:  # fmt: skip
        R, t = look_at(eye, at, up)
        K = intrinsics_from_fov(fov_degrees, image_size, eye.shape[0], eye.dtype, eye.device)
        return PerspectiveCamera(K, R, t, tuple(image_size))


def project_points(points: torch.Tensor, camera, image_size: tuple[int, int]) -> torch.Tensor:
    """points (B, N, 3) -> (B, N, 2) pixel coordinates (u right, v down; pixel centre c at u = c)
    for an (H, W) image, through any camera with ``transform``."""
    h, w = image_size
    s = min(h, w)
    ndc = camera.transform(points)
    u = (ndc[..., 0] * s + w - 1) / 2
    v = (h - 1 - ndc[..., 1] * s) / 2
    return torch.stack((u, v), dim=-1)
