"""A physically based reference for silhouettes: Mitsuba 3's box-filtered pixel coverage and its
unbiased vertex gradients (``direct_projective`` integrator).

The soft rasterizer blurs edges on purpose (sigma) and samples each pixel at its centre. In the
limit sigma -> 0 with k x k supersampling (render at k*S, average-pool k), its alpha tends to
the fraction of each pixel the mesh covers, which is what Mitsuba computes here: the mesh is an
area emitter of radiance 1 on black, seen through a pinhole whose projection is exactly the
project's :class:`renderers.cameras.PerspectiveCamera`, and filtered by a box of one pixel.
``direct_projective`` estimates the derivative of that coverage w.r.t. vertex positions without
bias (projective sampling of the silhouette), so the soft rasterizer's gradients can be checked
for direction against it.

Mitsuba (and drjit) are imported lazily, after :func:`renderers.llvm.require_llvm` has pointed
Dr.Jit at a working libLLVM and checked it in a subprocess. Variant: ``llvm_ad_rgb`` (CPU).

Camera mapping: :func:`opencv_sensor` (OpenCV x right, y down, z forward -> Mitsuba x left, y
up, z forward; the project's one such conversion). The reference supports only square pixels
(fx = fy) and centred principal points.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import torch

VARIANT = "llvm_ad_rgb"
_MI = None


def _mitsuba():
    """Import mitsuba once, with a working libLLVM, and select the CPU AD variant (on every call)."""
    global _MI
    if _MI is None:
        from ..llvm import require_llvm

        require_llvm("mitsuba reference")  # the llvm variant JITs: a bad libLLVM would abort the process
        try:
            import mitsuba as mi
        except ImportError as exc:
            raise RuntimeError(
                "mitsuba reference unavailable: pip install 'vmr[drjit]' (mitsuba==3.9.*)"
            ) from exc
        _MI = mi
    if _MI.variant() != VARIANT:  # the variant is process-global: other code may have switched it
        _MI.set_variant(VARIANT)
    return _MI


def available() -> str:
    """"available" or the reason Mitsuba cannot run here (with the fix)."""
    try:
        _mitsuba()
    except Exception as exc:  # reported, never swallowed
        return f"unavailable: {exc}"
    return "available"


@dataclass(frozen=True)
class Coverage:
    """What :func:`render_coverage` returns.

    Attributes:
        image: (H, W) float32, the fraction of each pixel the mesh covers (box filter), mean of
            the seeds; concretely image[r, c] is the coverage of the pixel whose centre is at
            OpenCV (u, v) = (c, r).
        vertex_grad: (V, 3) float32 d(sum(image * image_grad))/d(verts) in world space, mean of
            the seeds, or None without ``image_grad``.
        image_noise: mean |image_seed0 - image_seed1| / sqrt(2) per pixel over pixels (an estimate
            of the per-pixel standard error of one seed, over all pixels), 0 with one seed.
        grad_noise: ||grad_seed0 - grad_seed1|| / (sqrt(2) ||mean grad||): the relative standard
            error of one seed's gradient, or None.
    """

    image: torch.Tensor
    vertex_grad: torch.Tensor | None
    image_noise: float
    grad_noise: float | None


def opencv_sensor(K, R, t, image_size: tuple[int, int]) -> dict:
    """The fields of a Mitsuba ``perspective`` sensor that sees what an OpenCV pinhole sees.

    The one OpenCV -> Mitsuba conversion of the project (also used by ``vmr.data.render_mitsuba``);
    it imports no Mitsuba, so it is cheap and testable anywhere.

    Args:
        K: (3, 3) intrinsics in pixels, centre of pixel column c at u = c; square pixels, no skew.
        R: (3, 3), t: (3,) world -> camera (x right, y down, z forward). Arrays or tensors.
        image_size: (H, W) the intrinsics refer to.

    Returns:
        {"fov": degrees along x, "fov_axis": "x", "principal_point_offset_x": float,
        "principal_point_offset_y": float, "to_world": (4, 4) nested list of floats}. Concretely
        ``to_world = [[R^T D, -R^T t], [0, 0, 0, 1]]`` with D = diag(-1, -1, 1) (Mitsuba's camera
        frame is x left, y up, z forward), fov = 2 atan(W / (2 fx)), and the offsets are minus the
        principal point's shift from the image centre in units of W and H (Mitsuba's pixel centres
        are at c + 1/2, so a centred cx = (W - 1) / 2 gives offset 0).

    Raises:
        ValueError: non-square pixels or skew (fx != fy or K[0, 1] != 0).
    """
    K = torch.as_tensor(K, dtype=torch.float64)
    R = torch.as_tensor(R, dtype=torch.float64)
    t = torch.as_tensor(t, dtype=torch.float64).reshape(3)
    h, w = int(image_size[0]), int(image_size[1])
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    if abs(fx - fy) > 1e-6 * max(abs(fx), 1.0) or abs(float(K[0, 1])) > 1e-9:
        raise ValueError(f"K: Mitsuba's perspective sensor needs square pixels without skew (fx == fy, "
                         f"K[0, 1] == 0); got fx={fx}, fy={fy}, K[0, 1]={float(K[0, 1])}")  # fmt: skip
    m = torch.eye(4, dtype=torch.float64)
    m[:3, :3] = R.T @ torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))
    m[:3, 3] = -(R.T @ t)
    return {
        "fov": math.degrees(2 * math.atan(w / (2 * fx))),
        "fov_axis": "x",
        "principal_point_offset_x": (w / 2 - cx - 0.5) / w,
        "principal_point_offset_y": (h / 2 - cy - 0.5) / h,
        "to_world": m.tolist(),
    }


def _check_centred(K: torch.Tensor, image_size: tuple[int, int]) -> None:
    h, w = image_size
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if abs(cx - (w - 1) / 2) > 1e-6 or abs(cy - (h - 1) / 2) > 1e-6:
        raise ValueError(
            f"mitsuba reference: only a centred principal point is supported; got (cx, cy) = ({cx}, {cy}), "
            f"expected ({(w - 1) / 2}, {(h - 1) / 2})"
        )


def _write_ply(path: str, verts: torch.Tensor, faces: torch.Tensor) -> None:
    """Binary little-endian PLY (Mitsuba warns that ASCII is slow)."""
    import numpy as np

    v = verts.detach().cpu().numpy().astype("<f4")
    f = faces.detach().cpu().numpy().astype("<i4")
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {v.shape[0]}\nproperty float x\n"
              f"property float y\nproperty float z\nelement face {f.shape[0]}\n"
              "property list uchar int vertex_indices\nend_header\n")  # fmt: skip
    rows = np.empty(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rows["n"] = 3
    rows["i"] = f
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(v).tobytes())
        fh.write(rows.tobytes())


def build_scene(verts: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
                image_size: tuple[int, int], spp: int = 64, spp_grad: int | None = None):  # fmt: skip
    """A Mitsuba scene: the mesh as a one-sided area emitter (radiance 1, black BSDF) seen by a
    box-filtered pinhole matching ``PerspectiveCamera(K, R, t, image_size)``.

    verts (V, 3) world positions, faces (F, 3) counter-clockwise seen from outside (the emitting
    side faces along the right-hand normal, i.e. outwards). Returns (scene, params, key) with
    ``params[key]`` the flat vertex positions.
    """
    mi = _mitsuba()
    h, w = image_size
    spp_grad = spp_grad or spp
    _check_centred(K, image_size)
    sensor = opencv_sensor(K, R, t, image_size)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "mesh.ply")
        _write_ply(path, verts, faces)
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "direct_projective", "sppc": spp_grad, "sppp": spp_grad, "sppi": 1,
                           "guiding": "none"},
            "sensor": {
                "type": "perspective",
                **sensor,
                "near_clip": 1e-3,
                "far_clip": 1e4,
                "to_world": mi.ScalarTransform4f(sensor["to_world"]),
                "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"},
                         "pixel_format": "rgb", "sample_border": True},
                "sampler": {"type": "independent", "sample_count": spp},
            },
            "mesh": {
                "type": "ply",
                "filename": path,
                "face_normals": True,
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}},
            },
        })  # fmt: skip
    params = mi.traverse(scene)
    key = "mesh.vertex_positions"
    # the PLY loader may reorder nothing but stores float32; set exact positions again
    params[key] = mi.Float(verts.detach().float().cpu().reshape(-1).numpy())
    params.update()
    return scene, params, key


def render_coverage(verts: torch.Tensor, faces: torch.Tensor, camera=None, *, K=None, R=None, t=None,
                    image_size: tuple[int, int] | None = None, image_grad: torch.Tensor | None = None,
                    spp: int = 64, spp_grad: int | None = None, seeds: tuple[int, ...] = (0, 1)) -> Coverage:  # fmt: skip
    """Box-filtered coverage of a mesh, and optionally the vertex gradient of sum(image * image_grad).

    Args:
        verts: (V, 3) world positions; faces: (F, 3) int, CCW seen from outside.
        camera: a :class:`renderers.cameras.PerspectiveCamera` of batch 1 (or pass K (3, 3),
            R (3, 3), t (3,) and image_size (H, W) instead).
        image_grad: (H, W) upstream gradient dLoss/dimage (e.g. 2 (image - target)), or None.
        spp: samples per pixel of the image; spp_grad: of the gradient (default spp).
        seeds: independent renders, averaged; two or more give the noise estimates.

    Returns:
        :class:`Coverage`.
    """
    mi = _mitsuba()
    import drjit as dr

    if camera is not None:
        K, R, t, image_size = camera.K[0], camera.R[0], camera.t[0], tuple(camera.image_size)
    if K is None or R is None or t is None or image_size is None:
        raise ValueError("render_coverage: pass a PerspectiveCamera or K, R, t and image_size")
    h, w = image_size
    scene, params, key = build_scene(verts, faces, K, R, t, (h, w), spp, spp_grad)
    images, grads = [], []
    for seed in seeds:
        if image_grad is None:
            img = mi.render(scene, params, seed=seed, spp=spp)
            images.append(torch.tensor(img.numpy()[..., 0]))
            continue
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, seed=seed, seed_grad=seed + 7919)
        images.append(torch.tensor(img.numpy()[..., 0]))
        g = image_grad.detach().float().cpu().reshape(h, w, 1).expand(h, w, 3).contiguous()
        g[..., 1:] = 0  # one channel carries the loss (all channels are equal)
        dr.backward(dr.sum(img * mi.TensorXf(g.numpy()), axis=None))
        grads.append(torch.tensor(dr.grad(params[key]).numpy()).reshape(-1, 3))
        dr.disable_grad(params[key])
        params.update()
    image = torch.stack(images).mean(0)
    noise = float((images[0] - images[1]).abs().mean() / math.sqrt(2)) if len(images) > 1 else 0.0
    grad = gnoise = None
    if grads:
        grad = torch.stack(grads).mean(0)
        if len(grads) > 1:
            gnoise = float((grads[0] - grads[1]).norm() / math.sqrt(2) / grad.norm().clamp(min=1e-30))
    return Coverage(image=image, vertex_grad=grad, image_noise=noise, grad_noise=gnoise)


def cosine_similarity(a: torch.Tensor, b: torch.Tensor) -> float:
    """Cosine of the angle between two gradients of any shape (flattened)."""
    a, b = a.reshape(-1).double(), b.reshape(-1).double()
    return float(a @ b / (a.norm() * b.norm()).clamp(min=1e-300))
