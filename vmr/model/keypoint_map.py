"""Canonical keypoint map: where on the template surface each annotated keypoint lives.

ACMR (Li et al. 2020) locates each semantic keypoint on the canonical surface through the
texture flow: a texel whose flow samples the image at an annotated keypoint, in many images,
is that keypoint. Here the map lives on the renderer's (F, T = R^2) surface texels (the texel
table of :mod:`vmr.model.uv`) rather than on UV pixels, so keypoints on the UV seam or near a
pole are no harder than any other:

    heat[k, f, t] = sum over images i where keypoint k is visible of
                    vis_i(f, t) * exp(-|p_i(f, t) - kp_ik|^2 / (2 sigma^2)),

p_i(f, t) the image point (pixels) that texel t of face f samples (the flow at the texel's
table entry), kp_ik the annotated keypoint (pixels), vis_i(f, t) whether the z-buffer face at
the texel's projection on the predicted mesh is f (the caller computes it; an occluded texel
samples the occluder's colour, and without this test the mirror-side texel behind a visible
keypoint would collect its votes). No per-texel normalisation: a texel seen in more images
counts more. sigma is ``sigma_px`` pixels at ``reference_size`` px, scaled with the image's
shorter side (2 px at 64 px, 4 px at 128 px).

The peak of heat[k] gives face f_k and texel t_k; the texel's centre in barycentrics
(``renderers.textures.texel_barycentrics``, the renderer's own layout) names the same surface
point on every mesh of the template's topology (:meth:`KeypointMap.points`), which the
predicted camera then projects.

Coordinates: keypoints are NDC (x right, y up); flow is ``grid_sample`` units of the input crop
(x right, y down); ``renderers.sampling.ndc_to_grid`` converts, and one grid unit is W / 2
pixels across and H / 2 down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from renderers import checks
from renderers.sampling import image_hw, ndc_to_grid
from renderers.textures import texel_barycentrics


@dataclass(frozen=True)
class KeypointMapSettings:
    """sigma_px: Gaussian sigma in pixels at ``reference_size`` (scaled with the image's shorter side).
    chunk_elements: the most (image, keypoint, face, texel) Gaussians held at once (memory bound:
    two float tensors of this many elements; 2^22 is 32 MB in float32)."""

    sigma_px: float = 2.0
    reference_size: int = 64
    chunk_elements: int = 1 << 22

    def __post_init__(self):
        if not isinstance(self.sigma_px, (int, float)) or not math.isfinite(self.sigma_px) or self.sigma_px <= 0:
            raise ValueError(f"KeypointMapSettings.sigma_px={self.sigma_px!r}: expected a finite number > 0")
        for name in ("reference_size", "chunk_elements"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"KeypointMapSettings.{name}={v!r}: expected an int >= 1")


def surface_points(verts: torch.Tensor, faces: torch.Tensor, face: torch.Tensor, barycentric: torch.Tensor) -> torch.Tensor:
    """Points given by a face and barycentrics on every mesh: verts (B, V, 3), faces (F, 3), face (K,),
    barycentric (K, 3) -> (B, K, 3), unchecked (callers validate).

    Concretely, out[b, k] = sum_c barycentric[k, c] verts[b, faces[face[k], c]]; a face of -1 reads face 0,
    so its barycentrics must be 0 to give 0 there. Differentiable w.r.t. ``verts``.
    """
    corners = faces[face.to(faces.device).clamp(min=0)].long().to(verts.device)  # (K, 3)
    pts = verts.index_select(1, corners.reshape(-1)).reshape(verts.shape[0], len(face), 3, 3)
    return torch.einsum("kc,bkcx->bkx", barycentric.to(verts.device, verts.dtype), pts)


class KeypointMap:
    """Accumulates the heat of K keypoints over F faces x T texels, then picks each peak.

    Args:
        num_keypoints: K.
        num_faces: F of the template.
        texels_per_face: T = R * R (the texel table's second dimension).
        image_size: S or (H, W) of the network's input crops.
        settings: :class:`KeypointMapSettings`.
        device: where the (K, F, T) float64 heat lives.

    Use: :meth:`accumulate` on batches (no gradient), :meth:`finalize`, then :meth:`points` on any
    mesh; :meth:`reset` starts over. :meth:`state_dict` / :meth:`load_state_dict` carry the result.
    """

    def __init__(self, num_keypoints: int, num_faces: int, texels_per_face: int, image_size,
                 settings: KeypointMapSettings = KeypointMapSettings(), device=None):  # fmt: skip
        for name, v in (("num_keypoints", num_keypoints), ("num_faces", num_faces),
                        ("texels_per_face", texels_per_face)):  # fmt: skip
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}={v!r}: expected an int >= 1")
        if not isinstance(settings, KeypointMapSettings):
            raise TypeError(f"settings: expected KeypointMapSettings, got {type(settings).__name__}")
        self.texels_per_side = checks.texels_per_side(texels_per_face, "texels_per_face")
        self.num_keypoints, self.num_faces, self.texels_per_face = num_keypoints, num_faces, texels_per_face
        self.image_size = image_hw(image_size)
        self.settings = settings
        self.device = torch.device("cpu") if device is None else torch.device(device)
        self.reset()

    @property
    def sigma_px(self) -> float:
        """The Gaussian's sigma in pixels of this image size."""
        return self.settings.sigma_px * min(self.image_size) / self.settings.reference_size

    def reset(self) -> None:
        """Zero the heat and forget any result."""
        k, f, t = self.num_keypoints, self.num_faces, self.texels_per_face
        self.heat = torch.zeros(k, f, t, dtype=torch.float64, device=self.device)
        self.num_images = 0
        self.votes = torch.zeros(k, dtype=torch.long, device=self.device)  # images where k was visible
        self.face: torch.Tensor | None = None
        self.barycentric: torch.Tensor | None = None
        self.peak: torch.Tensor | None = None

    # ------------------------------------------------------------------ accumulation

    def _check(self, flow, visible, keypoints) -> dict:
        for name, x in (("flow_image_coords", flow), ("visible", visible), ("keypoints", keypoints)):
            checks.check_tensor(x, name)
        checks.check_float(flow, "flow_image_coords")
        checks.check_float(keypoints, "keypoints")
        dims = {"F": self.num_faces, "T": self.texels_per_face, "K": self.num_keypoints}
        checks.check_shape(flow, "flow_image_coords", ("B", "F", "T", 2), dims)
        checks.check_shape(visible, "visible", ("B", "F", "T"), dims)
        checks.check_shape(keypoints, "keypoints", ("B", "K", 3), dims)
        if visible.dtype != torch.bool:
            raise TypeError(f"visible: expected a bool tensor, got {visible.dtype}")
        checks.check_same_device(flow_image_coords=flow, visible=visible, keypoints=keypoints)
        checks.check_finite(flow, "flow_image_coords")
        checks.check_finite(keypoints, "keypoints")
        return dims

    @torch.no_grad()
    def accumulate(self, flow_image_coords: torch.Tensor, visible: torch.Tensor, keypoints: torch.Tensor) -> None:
        """Add a batch's votes to the heat.

        Args:
            flow_image_coords: (B, F, T, 2) float: where texel t of face f samples image b, in
                ``grid_sample`` units of the input crop (x right, y down; the texture flow at the
                texel table).
            visible: (B, F, T) bool: the z-buffer face at the texel's projection (predicted mesh
                and camera) is f.
            keypoints: (B, K, 3) float: x, y NDC (y up) and visibility (> 0.5 visible; an image
                without annotations passes zeros).

        Concretely, heat[k, f, t] += sum_b [keypoints[b, k, 2] > 0.5] visible[b, f, t]
        exp(-|px(flow[b, f, t]) - px(keypoints[b, k, :2])|^2 / (2 sigma_px^2)), px() in pixels.
        """
        dims = self._check(flow_image_coords, visible, keypoints)
        b, k, f, t = dims["B"], self.num_keypoints, self.num_faces, self.texels_per_face
        h, w = self.image_size
        dev, dtype = self.device, flow_image_coords.dtype
        flow = flow_image_coords.detach().to(dev)
        kp = keypoints.detach().to(dev, dtype)
        # pixels per grid unit (W / 2 across, H / 2 down), divided by sqrt(2) sigma: then the
        # Gaussian is exp(-|a - b|^2) of the scaled points
        unit = flow.new_tensor([w / 2, h / 2]) / (math.sqrt(2.0) * self.sigma_px)
        texel_pt = flow * unit  # (B, F, T, 2)
        kp_pt = ndc_to_grid(kp[..., :2], (h, w)) * unit  # (B, K, 2)
        kvis = (kp[..., 2] > 0.5).to(dtype)  # (B, K)
        weight = visible.to(dev, dtype)  # (B, F, T)
        step = max(1, self.settings.chunk_elements // (k * f * t))
        for s in range(0, b, step):
            c = slice(s, min(b, s + step))
            g = texel_pt[c, None, :, :, 0] - kp_pt[c, :, 0, None, None]  # (b, K, F, T)
            dy = texel_pt[c, None, :, :, 1] - kp_pt[c, :, 1, None, None]
            g = g.square_().add_(dy.square_()).neg_().exp_().mul_(weight[c, None]).mul_(kvis[c, :, None, None])
            self.heat += g.sum(0, dtype=torch.float64)  # float64 sums: the chunking changes no digit that matters
        self.num_images += b
        self.votes += (kp[..., 2] > 0.5).sum(0)
        self.face = self.barycentric = self.peak = None

    # ------------------------------------------------------------------ result

    def finalize(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Each keypoint's peak -> face (K,) int64 and barycentric (K, 3) (the peak texel's centre).

        Concretely, with (f_k, t_k) = argmax over (f, t) of heat[k], face[k] = f_k and
        barycentric[k] = texel_barycentrics(R)[t_k]; a keypoint with no positive heat (never
        visible, or never near a visible texel) gets face -1 and barycentric 0.

        Raises:
            RuntimeError: nothing accumulated since the last reset.
        """
        if self.num_images == 0:
            raise RuntimeError("KeypointMap.finalize: no images accumulated; call accumulate() first")
        flat = self.heat.reshape(self.num_keypoints, -1)
        peak, idx = flat.max(dim=1)
        defined = peak > 0
        face = torch.where(defined, idx // self.texels_per_face, -1)
        bary = texel_barycentrics(self.texels_per_side, torch.float32, self.device)[idx % self.texels_per_face]
        self.face, self.barycentric, self.peak = face, bary * defined[:, None], peak
        return self.face.clone(), self.barycentric.clone()

    @property
    def defined(self) -> torch.Tensor:
        """(K,) bool: keypoints with a peak (after :meth:`finalize`)."""
        self._need_result()
        return self.face >= 0

    def _need_result(self) -> None:
        if self.face is None:
            raise RuntimeError("KeypointMap: no result; call finalize() (or load_state_dict) first")

    def points(self, verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
        """The keypoints on meshes of the template's topology: verts (B, V, 3), faces (F, 3) -> (B, K, 3).

        Concretely, out[b, k] = sum_c barycentric[k, c] verts[b, faces[face[k], c]], and 0 where
        face[k] = -1 (see :attr:`defined`). Differentiable w.r.t. ``verts``.
        """
        self._need_result()
        checks.check_tensor(verts, "verts")
        checks.check_float(verts, "verts")
        checks.check_shape(verts, "verts", ("B", "V", 3))
        checks.check_tensor(faces, "faces")
        checks.check_shape(faces, "faces", (self.num_faces, 3))
        checks.check_index(faces, "faces", verts.shape[1], "V")
        return surface_points(verts, faces, self.face, self.barycentric)

    # ------------------------------------------------------------------ checkpoint

    def state_dict(self, include_heat: bool = False) -> dict:
        """Sizes, settings, the result (face, barycentric, peak; None before :meth:`finalize`), counts,
        and the (K, F, T) heat only when ``include_heat`` (a map is rebuilt each epoch, so a
        checkpoint normally carries the result alone)."""
        out = {
            "num_keypoints": self.num_keypoints, "num_faces": self.num_faces, "texels_per_face": self.texels_per_face,
            "image_size": list(self.image_size), "sigma_px": self.settings.sigma_px,
            "reference_size": self.settings.reference_size, "num_images": self.num_images,
            "votes": self.votes.cpu().clone(),
            "face": None if self.face is None else self.face.cpu().clone(),
            "barycentric": None if self.barycentric is None else self.barycentric.cpu().clone(),
            "peak": None if self.peak is None else self.peak.cpu().clone(),
        }  # fmt: skip
        if include_heat:
            out["heat"] = self.heat.cpu().clone()
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output; the sizes and settings must match this map's."""
        mine = {"num_keypoints": self.num_keypoints, "num_faces": self.num_faces,
                "texels_per_face": self.texels_per_face, "image_size": list(self.image_size),
                "sigma_px": self.settings.sigma_px, "reference_size": self.settings.reference_size}  # fmt: skip
        for key, want in mine.items():
            if key not in state:
                raise ValueError(f"KeypointMap.load_state_dict: missing {key!r}")
            got = list(state[key]) if key == "image_size" else state[key]
            if got != want:
                raise ValueError(f"KeypointMap.load_state_dict: {key}={got!r} does not match this map's {want!r}")
        self.reset()
        if state.get("heat") is not None:
            self.heat = state["heat"].to(self.device, torch.float64).reshape(self.heat.shape).clone()
        self.num_images = int(state.get("num_images", 0))
        self.votes = torch.as_tensor(state["votes"], dtype=torch.long, device=self.device).clone()
        if state.get("face") is not None:
            self.face = torch.as_tensor(state["face"], dtype=torch.long, device=self.device).clone()
            self.barycentric = torch.as_tensor(state["barycentric"], dtype=torch.float32, device=self.device).clone()
            self.peak = torch.as_tensor(state["peak"], dtype=torch.float64, device=self.device).clone()
            if self.face.shape != (self.num_keypoints,) or self.barycentric.shape != (self.num_keypoints, 3):
                raise ValueError("KeypointMap.load_state_dict: face / barycentric of the wrong shape")
