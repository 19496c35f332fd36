"""The single-view training objective: every loss term of a batch, unweighted.

One :class:`Objective` holds what the terms need and never changes during training: a
:class:`renderers.MeshRenderer` (the backend is only its name), the template's topology for the
Laplacian and ARAP, the perceptual distance. :meth:`Objective.terms` returns the unweighted
scalars by the names of :class:`vmr.model.losses.LossWeights`; a term whose weight is 0 is not
computed. Reductions (so that a weight means what it says) are those of :mod:`vmr.model.losses`
and :mod:`vmr.meshreg`: mask 1 - IoU per image, mean over the batch; Laplacian and ARAP sums over
vertices / directed edges, mean over the batch; keypoints the mean unsquared NDC distance over
visible keypoints; flow DT the mean over B F T; texture cycle the mean over the visible texels.

The texture term renders the predicted texture on the detached shape with the detached camera
(it trains the flow and the encoder only), unshaded, compared inside the mask.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch

import renderers
import renderers.auto
from vmr.meshreg import MeshTopology, arap_energy, laplacian_energy

from .losses import (
    LossWeights,
    camera_loss,
    deform_loss,
    flow_dt_loss,
    keypoint_loss,
    make_perceptual,
    mask_cover_loss,
    mask_distance_transform,
    mask_loss,
    texture_cycle_loss,
    texture_loss,
)
from .model import CategoryModel, Reconstruction


def default_sigma(image_size: int) -> float:
    """The coverage sharpness for S-pixel images: 1e-4 (256 / S)^2 (1e-4 at 256 px, as CMR's renderer)."""
    return 1e-4 * (256.0 / float(image_size)) ** 2


def trained_sigma_factor(model) -> float:
    """The sharpness a model's training ended at, as a factor on :func:`default_sigma` (``meta["sigma_factor"]``
    of a model file ``vmr train`` wrote; 1 for files without it). Test-time tuning uses it so that the mask
    loss does not reward outlines thinner than the ones the model was fitted to."""
    factor = (getattr(model, "meta", None) or {}).get("sigma_factor", 1.0)
    factor = 1.0 if factor is None else float(factor)
    if not factor > 0:
        raise ValueError(f"model meta sigma_factor={factor!r}: expected a number > 0")
    return factor


@dataclass(frozen=True)
class ObjectiveConfig:
    """Rendering and loss settings (weights live in :class:`LossWeights`).

    renderer: backend name ("auto": the fastest available for the device). sigma: None for
    :func:`default_sigma`. perceptual: a registered perceptual distance ("ssim": L1 + 1 - SSIM
    below 161 px, MS-SSIM from 161 px; "lpips-alex" with user-supplied weights). laplacian:
    "uniform" | "cotangent". arap_norm: "squared" | "l2".
    """

    renderer: str = "auto"
    sigma: float | None = None
    gamma: float = 1e-4
    perceptual: str = "ssim"
    laplacian: str = "uniform"
    arap_norm: str = "squared"


def resolve_renderer(name: str, device) -> str:
    """A backend name for ``device``: ``name`` itself, or for "auto" the fastest available there."""
    if name != "auto":
        renderers.get(name, device=device)  # clear error listing what is available
        return name
    return renderers.fastest(device)


class Objective:
    """Loss terms of a batch for one model and image size.

    Args:
        config: :class:`ObjectiveConfig`.
        model: the :class:`CategoryModel` (its faces and vertex count fix the topology).
        image_size: S of the square input crops.
        device: where the terms are computed.
    """

    def __init__(self, config: ObjectiveConfig, model: CategoryModel, image_size: int, device="cpu"):
        self.config = config
        self.device = torch.device(device)
        self.renderer_name = renderers.auto.resolve(config.renderer, self.device)
        self.sigma = default_sigma(image_size) if config.sigma is None else config.sigma
        settings = renderers.RasterSettings(image_size=int(image_size), sigma=self.sigma, gamma=config.gamma,
                                            texture_type="surface", background=(0.0, 0.0, 0.0))  # fmt: skip
        self.renderer = renderers.MeshRenderer(settings, renderer=self.renderer_name)
        self.topology = MeshTopology.from_faces(model.faces.cpu(), model.config.num_vertices).to(self.device)
        self.perceptual = make_perceptual(config.perceptual)
        self.image_size = int(image_size)

    def sharpened(self, factor: float) -> Objective:
        """This objective with sigma times ``factor`` (a schedule's step, ``TrainConfig.sigma_steps``); the
        topology and perceptual distance are shared, so the copy costs one settings object."""
        if not factor > 0:
            raise ValueError(f"Objective.sharpened: factor {factor!r} must be > 0")
        out = copy.copy(self)
        out.sigma = self.sigma * float(factor)
        settings = self.renderer.settings.replace(sigma=out.sigma)
        out.renderer = renderers.MeshRenderer(settings, renderer=self.renderer_name)
        return out

    def silhouette(self, rec: Reconstruction, faces: torch.Tensor) -> torch.Tensor:
        """(B, S, S) soft silhouettes of the reconstructions."""
        return self.renderer.silhouette(rec.verts, faces, rec.camera)

    def terms(self, model: CategoryModel, rec: Reconstruction, batch: dict, weights: LossWeights,
              camera_target: torch.Tensor | None = None) -> tuple[dict[str, torch.Tensor], dict]:  # fmt: skip
        """Unweighted loss terms of one batch -> ({name: scalar}, extras).

        batch: {"image" (B, 3, S, S), "mask" (B, S, S), "keypoints" (B, K, 3), "has_keypoints" (B,)}
        (:meth:`vmr.model.images.ImageSet.batch`). camera_target: (B, 7) cameras for the camera
        prior (needed when ``weights.camera > 0``). extras: {"silhouette": (B, S, S) detached,
        "perceptual": the metric that ran}.
        """
        active = weights.active()
        faces = model.faces
        out: dict[str, torch.Tensor] = {}
        extras: dict = {}
        sil = self.silhouette(rec, faces)
        extras["silhouette"] = sil.detach()
        if "mask" in active:
            out["mask"] = mask_loss(sil, batch["mask"])
        if "mask_cover" in active:
            out["mask_cover"] = mask_cover_loss(rec.camera.transform(rec.verts)[..., :2], batch["mask"])
        if "texture" in active:
            texture = rec.texture(batch["image"])
            cam = renderers.cameras.WeakPerspectiveCamera.from_vector(rec.prediction.cam.detach(),
                                                                      z_offset=rec.camera.z_offset)  # fmt: skip
            rgba = self.renderer(rec.verts.detach(), faces, texture, cam)
            t = texture_loss(rgba[:, :3], batch["image"], batch["mask"], self.perceptual)
            out["texture"] = t["loss"]
            extras["perceptual"] = t["metric"]
        if "texture_cycle" in active:
            ndc = self.projected_texels(model, rec)
            visible = self.texel_visibility(model, rec, ndc.detach())
            out["texture_cycle"] = texture_cycle_loss(rec.texels, renderers.sampling.ndc_to_grid(ndc, self.image_size),
                                                      visible)  # fmt: skip
        if "flow_dt" in active:
            out["flow_dt"] = flow_dt_loss(rec.texels, mask_distance_transform(batch["mask"]))
        if "laplacian" in active:
            out["laplacian"] = laplacian_energy(rec.verts, self.topology, self.config.laplacian, base=rec.base)
        if "arap" in active:
            out["arap"] = arap_energy(rec.verts, rec.base.detach(), self.topology, norm=self.config.arap_norm)
        if "deform" in active:
            out["deform"] = deform_loss(rec.prediction.dV)
        if "keypoint" in active:
            out["keypoint"] = self.keypoint_term(model, rec, batch)
        if "camera" in active:
            if camera_target is None:
                raise ValueError("weights.camera > 0 needs camera_target (B, 7)")
            out["camera"] = camera_loss(rec.prediction.cam, camera_target)
        return out, extras

    @staticmethod
    def projected_texels(model: CategoryModel, rec: Reconstruction) -> torch.Tensor:
        """(B, F, T, 2) NDC projections of the texel centres on the predicted meshes.

        Concretely, ``out[b, f, t] = camera_b(sum_c bary[t, c] verts[b, faces[f, c]])[:2]`` with
        ``bary`` the renderer's texel centres (``renderers.textures.texel_barycentrics``).
        """
        bary = renderers.textures.texel_barycentrics(model.texels_per_side, rec.verts.dtype, rec.verts.device)
        corners = renderers.face_vertices(rec.verts, model.faces)  # (B, F, 3, 3)
        points = torch.einsum("tc,bfcx->bftx", bary, corners)
        b, f, t, _ = points.shape
        return rec.camera.transform(points.reshape(b, f * t, 3))[..., :2].reshape(b, f, t, 2)

    @torch.no_grad()
    def texel_visibility(self, model: CategoryModel, rec: Reconstruction,
                         projected: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
        """(B, F, T) bool: texel t of face f is what the camera sees at that texel's pixel.

        Concretely, the texel centre (``renderers.textures.texel_barycentrics``) on the predicted
        mesh is projected by the predicted camera to its nearest pixel; it is visible when it lies
        in the image and the hard z-buffer's face there is f (occluded texels are not).
        ``projected``: those projections when the caller has them (:meth:`projected_texels`).
        """
        faces = model.faces
        b = rec.verts.shape[0]
        f, t = model.table.shape[:2]
        ndc = (self.projected_texels(model, rec) if projected is None else projected).reshape(b, f * t, 2)
        pix = renderers.sampling.ndc_to_pixel(ndc, self.image_size).round().long()
        inside = ((pix >= 0) & (pix < self.image_size)).all(-1)
        _, face_index = self.renderer.zbuffer(rec.verts, faces, rec.camera)  # (B, S, S)
        flat = pix[..., 1].clamp(0, self.image_size - 1) * self.image_size + pix[..., 0].clamp(0, self.image_size - 1)
        seen = face_index.reshape(b, -1).gather(1, flat)
        own = torch.arange(f, device=faces.device).repeat_interleave(t)
        return (inside & (seen == own[None])).reshape(b, f, t)

    @staticmethod
    def projected_keypoints(model: CategoryModel, rec: Reconstruction) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, K, 2) NDC projections of the model's keypoints on each mesh, and defined (K,) bool."""
        pts, defined = model.keypoints3d(rec.verts)
        return rec.camera.transform(pts)[..., :2], defined

    def keypoint_term(self, model: CategoryModel, rec: Reconstruction, batch: dict) -> torch.Tensor:
        proj, defined = self.projected_keypoints(model, rec)
        target = batch["keypoints"]
        if proj.shape[1] != target.shape[1]:
            raise ValueError(f"the model has {proj.shape[1]} keypoints, the batch {target.shape[1]}")
        visible = (target[..., 2] > 0.5) & batch["has_keypoints"][:, None] & defined[None]
        loss = keypoint_loss(proj, target[..., :2], visible)
        world = _world_size()
        if world > 1:  # normalise by the global batch's visible keypoints, so DDP's mean over ranks is the global mean
            local = visible.sum().to(loss.dtype)
            total = local.detach().clone()
            torch.distributed.all_reduce(total)
            loss = loss * local.clamp(min=1) * world / total.clamp(min=1)
        return loss


def _world_size() -> int:
    dist = torch.distributed
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1
