"""The swap losses of online adaptation: texture invariance and base-shape invariance.

Both pair each frame i of a batch with another frame j = perm[i] of the same batch, perm a random
derangement (no i is paired with itself), and both are symmetric: the "reverse" of pair (i, j)
is (j, i), i.e. the same loss with the inverse permutation. Each direction is a mean over the
batch and the two directions are averaged, so on a batch of identical frames either loss equals
its plain (unswapped) counterpart and a weight means what it means there.

- Texture invariance: the mesh and camera of frame i with the texture of frame j, perceptual
  distance to frame i inside mask i (as the plain texture term, shape and camera detached: this
  trains the texture flow and the encoder; the texture of frame j is sampled from frame j's image
  by frame j's flow).
- Base-shape invariance: the base shape of frame j plus the deformation of frame i, seen by the
  camera of frame i, soft negative IoU with mask i; not detached by default (the paper's loss:
  gradients reach both frames' shapes and frame i's camera), ``detach=True`` detaches the
  swapped-in base shape and the camera.
"""

from __future__ import annotations

import torch

from renderers.cameras import WeakPerspectiveCamera
from vmr.model.losses import mask_loss, texture_loss


def derangement(n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(n,) int64 random permutation with no fixed point (out[i] != i for every i), n >= 2.

    Uniform over derangements: random permutations are drawn until one has no fixed point (about
    e = 2.72 draws on average). Deterministic given ``generator``'s state.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ValueError(f"derangement: n={n!r}: expected an integer >= 2 (a single frame has no partner)")
    index = torch.arange(n)
    while True:
        perm = torch.randperm(n, generator=generator)
        if not bool((perm == index).any()):
            return perm


def inverse_permutation(perm: torch.Tensor) -> torch.Tensor:
    """(n,) permutation -> (n,) inverse: out[perm[i]] = i."""
    out = torch.empty_like(perm)
    out[perm] = torch.arange(len(perm), device=perm.device)
    return out


def _check_perm(perm: torch.Tensor, b: int) -> None:
    if not isinstance(perm, torch.Tensor) or perm.shape != (b,) or perm.dtype != torch.int64:
        shape = tuple(perm.shape) if isinstance(perm, torch.Tensor) else type(perm).__name__
        raise ValueError(f"perm: expected an int64 permutation of shape ({b},), got {shape}")
    if not torch.equal(torch.sort(perm.cpu()).values, torch.arange(b)):
        raise ValueError(f"perm: {perm.tolist()} is not a permutation of 0..{b - 1}")


def _both_directions(loss_of, perm: torch.Tensor) -> torch.Tensor:
    """0.5 (loss_of(perm) + loss_of(inverse(perm))): pairs (i, perm[i]) and their reverses."""
    return 0.5 * (loss_of(perm) + loss_of(inverse_permutation(perm)))


def texture_invariance_loss(renderer, perceptual, verts: torch.Tensor, faces: torch.Tensor,
                            camera: WeakPerspectiveCamera, texture: torch.Tensor, images: torch.Tensor,
                            masks: torch.Tensor, perm: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """Texture swapped between paired frames. -> scalar.

    renderer: a surface-texture :class:`renderers.MeshRenderer` (the objective's); perceptual: a
    :class:`vmr.model.losses.PerceptualLoss`; verts (B, V, 3); faces (F, 3); camera of batch B;
    texture (B, F, T, 3) each frame's surface texture (``Reconstruction.texture(images)``); images
    (B, 3, S, S); masks (B, S, S); perm (B,) a derangement.

    Concretely, with R(V, c, X) the unshaded render of mesh V textured X by camera c and
    P(a, b, m) = perceptual(a m, b m):
    loss = 0.5 mean_i P(R(sg V_i, sg c_i, X_perm[i]), I_i, M_i) + 0.5 mean_i P(R(sg V_i, sg c_i, X_inv[i]), I_i, M_i),
    sg = stop-gradient, inv the inverse permutation.
    """
    _check_perm(perm, verts.shape[0])
    cam = WeakPerspectiveCamera(camera.scale.detach(), camera.translation.detach(), camera.quaternion.detach(),
                                camera.z_offset)  # fmt: skip
    shape = verts.detach()

    def direction(p):
        rgba = renderer(shape, faces, texture[p], cam)
        return texture_loss(rgba[:, :3], images, masks, perceptual)["loss"]

    return _both_directions(direction, perm)


def base_invariance_loss(renderer, base: torch.Tensor, dV: torch.Tensor, faces: torch.Tensor,
                         camera: WeakPerspectiveCamera, masks: torch.Tensor, perm: torch.Tensor,
                         detach: bool = False) -> torch.Tensor:  # fmt: skip
    """Base shapes swapped between paired frames. -> scalar.

    renderer: a :class:`renderers.MeshRenderer`; base (B, V, 3) each frame's base shape
    sum_k beta_k V_k (``Reconstruction.base``); dV (B, V, 3) each frame's deformation; camera of
    batch B; masks (B, S, S); perm (B,) a derangement.

    Concretely, with Sil(V, c) the soft silhouette and L the soft negative IoU
    (:func:`vmr.model.losses.mask_loss`):
    loss = 0.5 L(Sil(base[perm] + dV, c), M) + 0.5 L(Sil(base[inv] + dV, c), M).
    Gradients reach both frames' predictions (the paper's loss); ``detach=True`` stops them at the
    swapped-in base shape and the camera, so the loss trains frame i's deformation only.
    """
    _check_perm(perm, base.shape[0])
    if base.shape != dV.shape:
        raise ValueError(f"base {tuple(base.shape)} and dV {tuple(dV.shape)} must have the same shape")
    if detach:
        camera = WeakPerspectiveCamera(camera.scale.detach(), camera.translation.detach(),
                                       camera.quaternion.detach(), camera.z_offset)  # fmt: skip
        base = base.detach()

    def direction(p):
        return mask_loss(renderer.silhouette(base[p] + dV, faces, camera), masks)

    return _both_directions(direction, perm)
