"""The coefficient anchor of online adaptation (an addition to the paper's losses, off by default).

Tuning on a video's silhouettes moves each frame's basis coefficients beta (the mixture of the
category's base shapes) toward whatever base fits the mask, which a silhouette does not pin down
in depth. The anchor keeps each frame's coefficients near the untuned model's predictions around
that frame (their mean over a centred run of 2 r + 1 frames, :func:`temporal_mean`, so that the
target itself does not jitter from frame to frame): it is computed from the model's own
predictions before adaptation, never from ground truth or masks, so it is a prior, not
supervision. ``docs/demo_ablation.md`` has what it measured.
"""

from __future__ import annotations

import torch


def coefficient_anchor_loss(beta: torch.Tensor, beta0: torch.Tensor) -> torch.Tensor:
    """Squared distance of the basis coefficients to their untuned values. -> scalar.

    beta (B, N_b): the coefficients of a batch's frames now; beta0 (B, N_b): the untuned model's
    coefficients of the same frames (no gradient). Concretely,
    loss = mean over b of sum over k of (beta[b, k] - beta0[b, k])^2.
    """
    if beta.ndim != 2 or beta.shape != beta0.shape:
        raise ValueError(f"beta {tuple(beta.shape)} and beta0 {tuple(beta0.shape)}: expected the same (B, N_b)")
    return ((beta - beta0.detach().to(beta)) ** 2).sum(dim=1).mean()


def temporal_mean(beta: torch.Tensor, radius: int) -> torch.Tensor:
    """Per-frame coefficients averaged over a centred run of frames. (N, N_b) -> (N, N_b).

    beta[n] are frame n's coefficients, frames in video order. Concretely,
    out[n] = mean over d in [-radius, radius] of beta[clamp(n + d, 0, N - 1)] (the ends repeat the
    first and last frame); radius 0 returns beta unchanged.
    """
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"radius={radius!r}: expected an integer >= 0")
    if beta.ndim != 2:
        raise ValueError(f"beta {tuple(beta.shape)}: expected (N, N_b)")
    n = beta.shape[0]
    index = torch.arange(n, device=beta.device)
    shifted = [beta[(index + d).clamp(0, n - 1)] for d in range(-radius, radius + 1)]
    return torch.stack(shifted).mean(dim=0)
