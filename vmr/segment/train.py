"""Training of the segmenter on rendered collections (``vmr train-segmenter``).

:func:`train_segmenter` reads the images and masks of one or more collections
(``RenderedCollection(root, split, ground_truth=False)``), resizes them to ``size`` px, and trains a
:class:`~vmr.segment.model.SegNet` with Adam on BCE + soft-Dice under random horizontal flips and
scale / shift jitter. All randomness (initialisation, batches, augmentation) comes from ``seed``,
so two runs with the same arguments on the same device give the same weights. The checkpoint
(written atomically at the end and every ``save_every`` steps) holds::

    {"kind": "vmr-segmenter", "version": 1, "net": SegNetConfig fields, "size": px, "step": int,
     "state_dict": weights, "optimizer": Adam state, "train": TrainSegmenterConfig fields, "val_iou": float|None}

:func:`load_segmenter` turns it back into a :class:`~vmr.segment.model.NetSegmenter`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from .model import MULTIPLE, NetSegmenter, SegNet, SegNetConfig

CHECKPOINT_KIND = "vmr-segmenter"
CHECKPOINT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class TrainSegmenterConfig:
    """Settings of :func:`train_segmenter` (see there)."""

    steps: int = 500
    batch: int = 16
    lr: float = 1e-3
    seed: int = 0
    size: int = 64
    save_every: int = 100
    scale_jitter: float = 0.2
    shift_jitter: float = 0.1

    def __post_init__(self):
        for name in ("steps", "batch", "size", "save_every", "seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < (0 if name == "seed" else 1):
                raise ValueError(f"{name}={value!r}: expected a {'non-negative' if name == 'seed' else 'positive'} int")
        if self.size % MULTIPLE:
            raise ValueError(f"size={self.size}: expected a multiple of {MULTIPLE}")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr={self.lr!r}: expected a positive finite number")
        for name in ("scale_jitter", "shift_jitter"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name}={getattr(self, name)!r}: expected a number in [0, 1)")


def _collection_dirs(collection_dirs) -> list[Path]:
    if isinstance(collection_dirs, (str, Path)):
        collection_dirs = [collection_dirs]
    dirs = [Path(d) for d in collection_dirs]
    if not dirs:
        raise ValueError("collection_dirs: expected at least one collection folder")
    for d in dirs:
        if not (d / "index.json").is_file():
            raise FileNotFoundError(f"collection {d}: no index.json (not a rendered collection folder)")
    return dirs


def load_pairs(collection_dirs, split: str, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """All (image, mask) pairs of ``split`` in the collections, resized to ``size`` px.

    Returns images (N, 3, size, size) float32 in [0, 1] and masks (N, 1, size, size) float32 in [0, 1]
    (bilinear, so borders are fractional). N may be 0.
    """
    from vmr.data import RenderedCollection

    images, masks = [], []
    for root in _collection_dirs(collection_dirs):
        for item in RenderedCollection(root, split=split, ground_truth=False):
            images.append(item["image"])
            masks.append(item["mask"])
    if not images:
        return torch.zeros(0, 3, size, size), torch.zeros(0, 1, size, size)
    x, m = torch.stack(images).float(), torch.stack(masks).float()
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
        m = F.interpolate(m, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return x, m


def augment(x: torch.Tensor, m: torch.Tensor, gen: torch.Generator, scale_jitter: float, shift_jitter: float):
    """Random flip + zoom + shift, the same for an image and its mask.

    x (B, 3, S, S), m (B, 1, S, S) -> same shapes. Concretely, out[b] samples in[b] at
    ``flip_b * s_b * p + t_b`` (normalised coordinates p), with s_b in [1 - scale_jitter, 1 + scale_jitter],
    t_b in [-shift_jitter, shift_jitter]^2 and flip_b = +-1 on x; outside, the border pixel repeats.
    """
    B = x.shape[0]
    u = torch.rand(B, 4, generator=gen).to(x.device)
    flip = torch.where(u[:, 0] < 0.5, -1.0, 1.0)
    s = 1.0 + scale_jitter * (2.0 * u[:, 1] - 1.0)
    t = shift_jitter * (2.0 * u[:, 2:] - 1.0)
    theta = torch.zeros(B, 2, 3, device=x.device)
    theta[:, 0, 0], theta[:, 1, 1] = flip * s, s
    theta[:, :, 2] = t
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    both = F.grid_sample(torch.cat([x, m], 1), grid, mode="bilinear", padding_mode="border", align_corners=False)
    return both[:, :3], both[:, 3:]


def segmentation_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """BCE + soft Dice; logits, target (B, 1, H, W) -> scalar.

    Concretely, mean_pixels BCE(logits, target) + mean_b (1 - (2 sum p t + 1) / (sum p + sum t + 1)), p = sigmoid.
    """
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits).flatten(1)
    t = target.flatten(1)
    dice = 1.0 - (2.0 * (p * t).sum(1) + 1.0) / (p.sum(1) + t.sum(1) + 1.0)
    return bce + dice.mean()


def mean_iou(pred: np.ndarray, target: np.ndarray) -> float:
    """Mean over images of |pred & target| / |pred | target|; pred, target (N, H, W) bool.
    An image whose union is empty counts as 1."""
    inter = (pred & target).reshape(len(pred), -1).sum(1)
    union = (pred | target).reshape(len(pred), -1).sum(1)
    return float(np.mean(np.where(union > 0, inter / np.maximum(union, 1), 1.0)))


def evaluate_segmenter(segmenter, collection_dirs, split: str = "val") -> float | None:
    """Mean IoU of ``segmenter`` (a :class:`~vmr.segment.model.Segmenter`) on the stored crops of ``split``
    (images quantised to uint8, masks thresholded at 0.5); None when the split is empty."""
    from vmr.data import RenderedCollection

    preds, targets = [], []
    for root in _collection_dirs(collection_dirs):
        for item in RenderedCollection(root, split=split, ground_truth=False):
            frame = (item["image"].permute(1, 2, 0).numpy() * 255.0 + 0.5).clip(0, 255).astype(np.uint8)
            preds.append(np.asarray(segmenter(frame), dtype=bool).reshape(1, -1))
            targets.append(item["mask"][0].numpy().reshape(1, -1) > 0.5)
    if not preds:
        return None
    return float(np.mean([mean_iou(p, t) for p, t in zip(preds, targets, strict=True)]))


def _checkpoint(net, opt, config: TrainSegmenterConfig, step: int, val_iou) -> dict:
    return {"kind": CHECKPOINT_KIND, "version": CHECKPOINT_VERSION, "net": dataclasses.asdict(net.config),
            "size": config.size, "step": step, "state_dict": net.state_dict(), "optimizer": opt.state_dict(),
            "train": dataclasses.asdict(config), "val_iou": val_iou}  # fmt: skip


def train_segmenter(collection_dirs, out, steps: int = 500, batch: int = 16, lr: float = 1e-3, device="cpu",
                    seed: int = 0, size: int = 64, save_every: int = 100, net_config: SegNetConfig | None = None,
                    progress: bool = True) -> dict:  # fmt: skip
    """Train a :class:`SegNet` on the ``train`` split of the collections; save it to ``out``.

    Args:
        collection_dirs: a collection folder or a list of them (``vmr data collection`` layout).
        out: the checkpoint file (written atomically every ``save_every`` steps and at the end).
        steps, batch, lr: Adam steps, images per step, learning rate.
        device: "cpu" or "cuda[:i]"; data stay on the CPU, batches move to the device.
        seed: all randomness (initialisation, batch draws, augmentation).
        size: training resolution (px, multiple of 16); also the resolution the loaded segmenter runs at.

    Returns:
        {"out": path, "steps": int, "train_images": N, "val_images": M, "final_loss": float,
         "val_iou": float or None (None when the val split is empty)}.
    """
    from vmr.checkpoint import atomic_torch_save

    config = TrainSegmenterConfig(steps=steps, batch=batch, lr=lr, seed=seed, size=size, save_every=save_every)
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device={device!r}: not a torch device ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device}: CUDA is not available")
    out = Path(out)
    x, m = load_pairs(collection_dirs, "train", size)
    if len(x) == 0:
        raise ValueError(f"collections {[str(d) for d in _collection_dirs(collection_dirs)]}: no train images")
    with torch.random.fork_rng(devices=[]):  # initialise from the seed without touching the global stream
        torch.manual_seed(seed)
        net = SegNet(net_config).to(device)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    loss_value = float("nan")
    bar = tqdm(range(1, steps + 1), desc="train-segmenter", disable=not progress, dynamic_ncols=True)
    for step in bar:
        idx = torch.randint(len(x), (batch,), generator=gen)
        xb, mb = augment(x[idx].to(device), m[idx].to(device), gen, config.scale_jitter, config.shift_jitter)
        loss = segmentation_loss(net(xb), mb)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        loss_value = float(loss.detach())
        bar.set_postfix(loss=f"{loss_value:.4f}")
        if step % save_every == 0 and step != steps:
            atomic_torch_save(_checkpoint(net, opt, config, step, None), out)
    net.eval()
    val_iou = evaluate_segmenter(NetSegmenter(net, size=size, device=device), collection_dirs, "val")
    atomic_torch_save(_checkpoint(net, opt, config, steps, val_iou), out)
    n_val = len(load_pairs(collection_dirs, "val", size)[0]) if val_iou is not None else 0
    if progress:
        print(f"train-segmenter: {steps} steps, loss {loss_value:.4f}, val IoU "
              f"{'n/a (empty val split)' if val_iou is None else f'{val_iou:.4f}'}; saved {out}")  # fmt: skip
    return {"out": str(out), "steps": steps, "train_images": len(x), "val_images": n_val, "final_loss": loss_value,
            "val_iou": val_iou}  # fmt: skip


def load_segmenter(path, device="cpu", threshold: float = 0.0, size: int | None = None) -> NetSegmenter:
    """The :class:`NetSegmenter` saved by :func:`train_segmenter` at ``path``; it runs at ``size`` px on the
    frame's longer side (default: the training size).

    Raises FileNotFoundError / vmr.errors.CheckpointError (unreadable) / ValueError (not a segmenter checkpoint).
    """
    from vmr.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path, map_location="cpu")
    if not isinstance(ckpt, dict) or ckpt.get("kind") != CHECKPOINT_KIND:
        kind = ckpt.get("kind") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"{path}: not a segmenter checkpoint (kind {kind!r}, expected {CHECKPOINT_KIND!r})")
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: segmenter checkpoint version {ckpt.get('version')!r}, expected {CHECKPOINT_VERSION}")
    net = SegNet(SegNetConfig(**ckpt["net"]))
    net.load_state_dict(ckpt["state_dict"])
    return NetSegmenter(net, size=int(ckpt["size"]) if size is None else size, device=device, threshold=threshold)
