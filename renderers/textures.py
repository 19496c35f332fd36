"""Textures: a UV image -> per-face surface texels, with the spec's texel centres.

A face with R x R texels (spec step 7) stores R*R colours; texel k has a centre w' in the face's
barycentric coordinates (:func:`texel_barycentrics`). Given per-corner UVs, the texel centres
map to UV points, where the UV image is sampled bilinearly (``grid_sample``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from . import checks


def texel_barycentrics(r: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """(R*R, 3) barycentric centre w' of each surface texel k (spec step 7).

    With q = k mod R, s = k div R: lower half of cell (q, s) if q + s <= R - 1, centre
    ((q + 1/3)/R, (s + 1/3)/R); otherwise the upper half of cell (R-1-q, R-1-s), centre
    ((R - q - 1/3)/R, (R - s - 1/3)/R). The third weight is the rest.
    """
    if r < 1:
        raise ValueError(f"texels per side R must be >= 1, got {r}")
    k = torch.arange(r * r, device=device)
    q, s = (k % r).to(dtype), torch.div(k, r, rounding_mode="floor").to(dtype)
    lower = (q + s) <= r - 1
    w0 = torch.where(lower, (q + 1 / 3) / r, (r - q - 1 / 3) / r)
    w1 = torch.where(lower, (s + 1 / 3) / r, (r - s - 1 / 3) / r)
    return torch.stack((w0, w1, 1 - w0 - w1), dim=-1)


def texel_uvs(face_uvs: torch.Tensor, r: int) -> torch.Tensor:
    """face_uvs (F, 3, 2) or (B, F, 3, 2) per-corner UVs in [0, 1] -> (..., F, R*R, 2) UV of each texel centre."""
    w = texel_barycentrics(r, face_uvs.dtype, face_uvs.device)
    return torch.einsum("tk,...fkc->...ftc", w, face_uvs)


def sample_uv_image(uv_image: torch.Tensor, uvs: torch.Tensor, align_corners: bool = False) -> torch.Tensor:
    """Bilinear samples of a UV image.

    Args:
        uv_image: (B, 3, Huv, Wuv) colours (the model's predicted texture map).
        uvs: (B, F, T, 2) or (F, T, 2) (shared by the batch) UVs in [0, 1]; u right, v up: v = 0
            is the bottom row of the image (the OBJ convention, which ``vmr.data`` stores).
            glTF's TEXCOORD_n is v-down (v = 0 is the top row): pass (u, 1 - v) for glTF UVs.
        align_corners: ``grid_sample``'s flag. False (default): u = 0 and u = 1 are the outer
            edges of the first and last texel columns; True: their centres.

    Returns:
        (B, F, T, 3) surface textures for the rasterizer. Concretely, with the default,
        ``out[b, f, t]`` is ``uv_image[b, :, r, c]`` interpolated at column c = u Wuv - 1/2,
        row r = (1 - v) Huv - 1/2 (border values outside). Differentiable w.r.t. both inputs
        (the model's texture flow predicts ``uvs``).

    How it differs from :func:`renderers.sampling.sample_at_ndc` (which samples rendered or input
    images at the renderer's NDC points): UVs span [0, 1] over each side of the texture whatever
    its aspect ratio, with v up from the bottom edge; NDC spans [-1, 1] over the shorter side of
    the image (pixels square), y up from the image centre. Both use ``grid_sample`` with
    ``padding_mode="border"``; here the grid is ``(2u - 1, 1 - 2v)``.
    """
    checks.check_tensor(uv_image, "uv_image")
    checks.check_float(uv_image, "uv_image")
    checks.check_shape(uv_image, "uv_image", ("B", 3, "Huv", "Wuv"))
    b = uv_image.shape[0]
    if uvs.dim() == 3:
        uvs = uvs.unsqueeze(0).expand(b, *uvs.shape)
    checks.check_shape(uvs, "uvs", (b, "F", "T", 2))
    checks.check_same_device(uv_image=uv_image, uvs=uvs)
    grid = torch.stack((uvs[..., 0] * 2 - 1, 1 - uvs[..., 1] * 2), dim=-1).to(uv_image.dtype)
    out = F.grid_sample(uv_image, grid, mode="bilinear", padding_mode="border", align_corners=align_corners)
    return out.permute(0, 2, 3, 1)


def uv_to_surface_textures(uv_image: torch.Tensor, face_uvs: torch.Tensor, r: int) -> torch.Tensor:
    """UV image (B, 3, Huv, Wuv) and per-corner UVs (F, 3, 2) -> (B, F, R*R, 3) surface textures."""
    return sample_uv_image(uv_image, texel_uvs(face_uvs, r))
