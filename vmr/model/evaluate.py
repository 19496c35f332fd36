"""``vmr evaluate``: mask IoU, PCK@0.1 and Chamfer distance of a model on a rendered collection's split.

``vmr evaluate --checkpoint C --data DIR [--split test] [--json F] [--renderer auto] [--device cpu]
[--zero-dv] [--max-images N] [--chamfer-every K] [--chamfer-points P]``

The collection is read with its ground truth (:class:`vmr.data.RenderedCollection` with
``load_mesh=True``): the asset of each image and its posed mesh, used here for scoring only.
The model sees each crop as stored (the collection's crop rule), in eval mode, without flips.

Metrics (per image, then per group):

- mask IoU, the headline ``iou_hard``: the mesh's hard silhouette (:func:`vmr.eval.iou.silhouette_masks`:
  a pixel is inside where its centre is inside a projected face) against the mask, |P & M| / |P | M|
  (:func:`vmr.eval.iou.mask_iou`); a group's value is the mean over its images. ``iou``: the same with
  the training objective's soft silhouette (its renderer and sigma) above 0.5. At 64 px the training
  sigma (1.6 px^2) grows the soft silhouette by about a pixel all round, which on thin legs raises
  ``iou`` well above ``iou_hard``: kept for comparison with earlier results only.
- PCK@0.1: a visible keypoint is correct when its projection (the model's keypoints on the
  predicted mesh, :meth:`Objective.projected_keypoints`) lies within 0.1 x the longer side of
  the mask's bounding box (:func:`vmr.eval.keypoints.mask_box_side`); a group's value is the
  mean over keypoints of each keypoint's fraction correct over the group's images where it is
  visible (:func:`vmr.eval.keypoints.pck_per_keypoint`). NaN (JSON null) when the model has no
  keypoints or no keypoint is visible.
- Chamfer: :func:`vmr.eval.chamfer.chamfer_distance` (normalised meshes, 10k points each, ICP;
  one-sided pred -> GT and symmetric) between the predicted mesh and the GT mesh, on every
  ``chamfer_every``-th evaluated image (0: none) to keep CPU time bounded; a group's value is the
  mean over its scored images.

Groups: "all", "seen" and "held_out" (assets the collection holds out, ``index.json``), and each
asset. ``--zero-dv`` evaluates the shapes with dV set to zero at test time (``verts = base``:
the paper's Table 1 row "dV zeroed").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from renderers.auto import resolve
from vmr.data import RenderedCollection
from vmr.eval.chamfer import ChamferProtocol, chamfer_distance
from vmr.eval.keypoints import mask_box_side, mean_pck, pck_per_keypoint

from .model import CategoryModel, Reconstruction
from .objective import Objective, ObjectiveConfig
from .validation import mask_ious


@dataclass(frozen=True)
class EvaluateConfig:
    """Settings of :func:`evaluate`.

    split: the collection split. zero_dv: dV zeroed at test time. max_images: evaluate the first
    N images of the split (None: all). chamfer_every: Chamfer on every K-th evaluated image (0:
    none). chamfer: the :class:`ChamferProtocol`. pck_alpha: the PCK threshold's fraction of the
    mask box's longer side.
    """

    split: str = "test"
    renderer: str = "auto"
    device: str = "cpu"
    zero_dv: bool = False
    batch_size: int = 16
    max_images: int | None = None
    chamfer_every: int = 1
    chamfer: ChamferProtocol = field(default_factory=ChamferProtocol)
    pck_alpha: float = 0.1

    def __post_init__(self):
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise ValueError(f"EvaluateConfig.batch_size={self.batch_size!r}: expected a positive integer")
        if self.max_images is not None and (not isinstance(self.max_images, int) or self.max_images < 1):
            raise ValueError(f"EvaluateConfig.max_images={self.max_images!r}: expected a positive integer or None")
        if isinstance(self.chamfer_every, bool) or not isinstance(self.chamfer_every, int) or self.chamfer_every < 0:
            raise ValueError(f"EvaluateConfig.chamfer_every={self.chamfer_every!r}: expected an integer >= 0 (0: none)")
        if not isinstance(self.chamfer, ChamferProtocol):
            raise TypeError(f"EvaluateConfig.chamfer: expected a ChamferProtocol, got {type(self.chamfer).__name__}")
        if not 0 < self.pck_alpha <= 1:
            raise ValueError(f"EvaluateConfig.pck_alpha={self.pck_alpha!r}: expected a number in (0, 1]")

    @property
    def variant(self) -> str:
        return "zero_dv" if self.zero_dv else "full"


@dataclass
class ImageScore:
    """One image's scores: iou; keypoints (K, 2) projected and target NDC, visible (K,) bool, side
    the PCK reference (NDC); chamfer: a :meth:`ChamferResult.to_dict` or None (not scored)."""

    id: str
    asset: str
    iou: float
    iou_hard: float
    projected: np.ndarray
    target: np.ndarray
    visible: np.ndarray
    side: float
    chamfer: dict | None = None

    def to_dict(self, alpha: float) -> dict:
        dist = np.linalg.norm(self.projected - self.target, axis=-1)
        correct = (dist < alpha * self.side) & self.visible
        return {"id": self.id, "asset": self.asset, "iou": self.iou, "iou_hard": self.iou_hard,
                "keypoints_visible": int(self.visible.sum()),
                "keypoints_correct": int(correct.sum()), "chamfer": self.chamfer}  # fmt: skip


def reconstruct(model: CategoryModel, images: torch.Tensor, zero_dv: bool) -> Reconstruction:
    """The model's reconstruction of (B, 3, S, S) images; with ``zero_dv`` the shapes are the bases'
    mix alone (``verts = base``; camera, texture and keypoint definitions unchanged)."""
    rec = model(images)
    return dataclasses.replace(rec, verts=rec.base) if zero_dv else rec


@torch.no_grad()
def score_batch(model: CategoryModel, objective: Objective, items: list[dict], config: EvaluateConfig,
                chamfer_flags: list[bool]) -> list[ImageScore]:  # fmt: skip
    """Scores of a list of collection items (:class:`vmr.data.DatasetItem` with ``gt_`` entries).

    chamfer_flags (B,): which items get a Chamfer distance. Concretely, ``iou[b]`` and ``iou_hard[b]`` are
    :func:`vmr.model.validation.mask_ious` of item b (soft and hard silhouette), and keypoints are visible
    where the item marks them visible, it has keypoints and the model defines them.
    """
    dev = objective.device
    images = torch.stack([it["image"] for it in items]).to(dev)
    masks = torch.stack([it["mask"][0] for it in items]).to(dev)
    rec = reconstruct(model, images, config.zero_dv)
    ious, ious_hard = (x.cpu().numpy() for x in mask_ious(objective, rec, model.faces, masks > 0.5))
    sides = mask_box_side(masks).cpu().numpy()
    kp = torch.stack([it["keypoints"] for it in items])  # (B, K, 3)
    has = torch.tensor([bool(it["has_keypoints"]) for it in items])
    if model.keypoint_source != "none" and kp.shape[1]:
        proj, defined = objective.projected_keypoints(model, rec)
        proj, defined = proj.cpu(), defined.cpu()
        if proj.shape[1] != kp.shape[1]:
            raise ValueError(f"the model has {proj.shape[1]} keypoints, the collection {kp.shape[1]}")
        visible = (kp[..., 2] > 0.5) & has[:, None] & defined[None]
    else:  # nothing to score: PCK stays undefined
        proj = torch.zeros(kp.shape[0], kp.shape[1], 2)
        visible = torch.zeros(kp.shape[:2], dtype=torch.bool)
    faces = model.faces.cpu().numpy()
    out = []
    for b, it in enumerate(items):
        cd = None
        if chamfer_flags[b]:
            cd = chamfer_distance(rec.verts[b].cpu().numpy(), faces, it["gt_vertices"].numpy(), it["gt_faces"].numpy(),
                                  config.chamfer).to_dict()  # fmt: skip
        out.append(ImageScore(str(it["id"]), str(it["gt_asset"]), float(ious[b]), float(ious_hard[b]), proj[b].numpy(),
                              kp[b, :, :2].numpy(), visible[b].numpy(), float(sides[b]), cd))  # fmt: skip
    return out


def _nan_to_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def summarize(scores: list[ImageScore], keypoint_names: list[str], alpha: float) -> dict:
    """One group's metrics: {"images", "iou", "iou_hard", "pck", "pck_per_keypoint" {name: fraction or None},
    "chamfer_images", "chamfer_pred_to_gt", "chamfer_gt_to_pred", "chamfer_symmetric"} (None where undefined)."""
    out = {"images": len(scores), "iou": float(np.mean([s.iou for s in scores])) if scores else None,
           "iou_hard": float(np.mean([s.iou_hard for s in scores])) if scores else None}
    k = scores[0].visible.shape[0] if scores else 0
    if k:
        frac, counts = pck_per_keypoint(np.stack([s.projected for s in scores]), np.stack([s.target for s in scores]),
                                        np.stack([s.visible for s in scores]), np.array([s.side for s in scores]),
                                        alpha)  # fmt: skip
        out["pck"] = mean_pck(frac, counts)
        names = keypoint_names if len(keypoint_names) == k else [str(i) for i in range(k)]
        out["pck_per_keypoint"] = {n: _nan_to_none(float(f)) for n, f in zip(names, frac)}
    else:
        out["pck"], out["pck_per_keypoint"] = None, {}
    scored = [s.chamfer for s in scores if s.chamfer is not None]
    out["chamfer_images"] = len(scored)
    for key in ("pred_to_gt", "gt_to_pred", "symmetric"):
        out[f"chamfer_{key}"] = float(np.mean([c[key] for c in scored])) if scored else None
    return out


def held_out_assets(reader: RenderedCollection) -> set[str]:
    """Names of the assets the collection's ``index.json`` marks held out."""
    return {name for name, a in reader.index.get("assets", {}).items() if a.get("held_out")}


def evaluate(model: CategoryModel, data, config: EvaluateConfig | None = None, progress: bool = True) -> dict:
    """Evaluate ``model`` on split ``config.split`` of the collection at ``data``.

    Returns {"data", "split", "variant", "renderer", "image_size", "chamfer_protocol", "groups":
    {"all", "seen", "held_out": metrics}, "assets": {asset: metrics}, "images": [per image]}, the
    metrics of :func:`summarize`. Raises ValueError when the split has no images.
    """
    config = config or EvaluateConfig()
    reader = RenderedCollection(data, split=config.split, load_mesh=True)
    n = len(reader) if config.max_images is None else min(len(reader), config.max_images)
    if n == 0:
        raise ValueError(f"collection {str(data)!r} has no images in split {config.split!r}")
    trained_on = (getattr(model, "meta", None) or {}).get("keypoint_names")
    if trained_on and reader.keypoint_names and list(trained_on) != list(reader.keypoint_names):
        raise ValueError(f"the model's keypoints ({(model.meta or {}).get('category', '?')}: {list(trained_on)}) are "
                         f"not those of collection {str(data)!r} ({list(reader.keypoint_names)}): a model of another "
                         "category?")  # fmt: skip
    first = reader[0]
    size = int(first["image"].shape[-1])
    device = torch.device(config.device)
    model = model.to(device).eval()
    objective = Objective(ObjectiveConfig(renderer=resolve(config.renderer, device)), model, size, device)
    scores: list[ImageScore] = []
    t0 = time.time()
    every = config.chamfer_every
    for start in tqdm(range(0, n, config.batch_size), desc=f"evaluating {config.split}", disable=not progress,
                      leave=False):  # fmt: skip
        index = range(start, min(start + config.batch_size, n))
        items = [first if i == 0 else reader[i] for i in index]
        scores += score_batch(model, objective, items, config, [every > 0 and i % every == 0 for i in index])
    held = held_out_assets(reader)
    names = list(reader.keypoint_names)
    groups = {"all": scores, "seen": [s for s in scores if s.asset not in held],
              "held_out": [s for s in scores if s.asset in held]}  # fmt: skip
    assets = sorted({s.asset for s in scores})
    return {
        "data": str(data),
        "split": config.split,
        "variant": config.variant,
        "renderer": objective.renderer_name,
        "image_size": size,
        "pck_alpha": config.pck_alpha,
        "chamfer_every": every,
        "chamfer_protocol": config.chamfer.to_dict(),
        "held_out_assets": sorted(held),
        "seconds": time.time() - t0,
        "groups": {g: summarize(v, names, config.pck_alpha) for g, v in groups.items()},
        "assets": {a: summarize([s for s in scores if s.asset == a], names, config.pck_alpha) for a in assets},
        "images": [s.to_dict(config.pck_alpha) for s in scores],
    }


def _cell(x, fmt: str = "{:.3f}") -> str:
    return "-" if x is None else fmt.format(x)


def format_table(result: dict) -> str:
    """The result of :func:`evaluate` as a text table: one row per group and per asset."""
    head = (f"{'group / asset':<28} {'images':>6} {'IoU hard':>8} {'IoU soft':>8} {'PCK@0.1':>8} {'CD p->gt':>8} "
            f"{'CD sym':>8} {'CD n':>5}")
    lines = [f"split {result['split']}, variant {result['variant']}, renderer {result['renderer']}", head,
             "-" * len(head)]  # fmt: skip
    rows = [(g, m) for g, m in result["groups"].items() if m["images"]] + list(result["assets"].items())
    for name, m in rows:
        lines.append(f"{name:<28} {m['images']:>6} {_cell(m.get('iou_hard')):>8} {_cell(m['iou']):>8} "
                     f"{_cell(m['pck']):>8} {_cell(m['chamfer_pred_to_gt'], '{:.4f}'):>8} "
                     f"{_cell(m['chamfer_symmetric'], '{:.4f}'):>8} {m['chamfer_images']:>5}")  # fmt: skip
    return "\n".join(lines)


def _json_safe(x):
    """NaN / Inf -> None, recursively (JSON has no NaN)."""
    if isinstance(x, float):
        return _nan_to_none(x)
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


# ------------------------------------------------------------------------------ command line


def add_evaluate_command(sub) -> argparse.ArgumentParser:
    """Register ``evaluate`` on the ``vmr`` command's subparsers."""
    d = EvaluateConfig()
    sp = sub.add_parser("evaluate", help="mask IoU, PCK@0.1 and Chamfer of a model on a rendered collection",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)  # fmt: skip
    sp.add_argument("--checkpoint", required=True, help="model file or training checkpoint")
    sp.add_argument("--data", required=True, help="rendered collection folder (vmr data collection)")
    sp.add_argument("--split", default=d.split, choices=("train", "val", "test", "all"))
    sp.add_argument("--json", default=None, help="also write the results (per group, asset and image) here")
    sp.add_argument("--renderer", default=d.renderer, help="renderer backend (auto: the fastest available)")
    sp.add_argument("--device", default=d.device, help="cpu or cuda")
    sp.add_argument("--zero-dv", action="store_true", help="zero dV at test time (Table 1's 'dV zeroed' row)")
    sp.add_argument("--max-images", type=int, default=None, help="evaluate at most N images of the split")
    sp.add_argument("--chamfer-every", type=int, default=d.chamfer_every,
                    help="Chamfer distance on every K-th evaluated image (0: none)")  # fmt: skip
    sp.add_argument("--chamfer-points", type=int, default=d.chamfer.num_points, help="points sampled per mesh")
    sp.add_argument("--batch-size", type=int, default=d.batch_size)
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=cmd_evaluate)
    return sp


def cmd_evaluate(args) -> int:
    """Bad input raises ValueError / FileNotFoundError with a one-line message (``vmr.cli.main``
    prints it as ``vmr evaluate: error: ...`` and exits 2)."""
    from .predict import load_predictor_model

    path = Path(args.checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"--checkpoint {args.checkpoint}: no such file")
    config = EvaluateConfig(split=args.split, renderer=args.renderer, device=args.device, zero_dv=args.zero_dv,
                            batch_size=args.batch_size, max_images=args.max_images, chamfer_every=args.chamfer_every,
                            chamfer=ChamferProtocol(num_points=args.chamfer_points))  # fmt: skip
    RenderedCollection(args.data, split=config.split)  # a bad --data fails before the model loads
    model = load_predictor_model(path, config.device)
    result = evaluate(model, args.data, config, progress=not args.quiet)
    result = _json_safe({"checkpoint": str(path), "model_meta": getattr(model, "meta", {}) or {}, **result})
    print(format_table(result))
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1, default=str))
        print(f"wrote {out}")
    return 0
