"""Scoring a video's per-frame predictions, and ``vmr evaluate-video``: the paper's Table 2 rows that exist here.

``vmr evaluate-video [--checkpoint [NAME=]C ... | --category K] --video V [--masks M] [--out DIR]``

Rows (Li et al. 2020, Table 2): every checkpoint per frame without tuning (label ``NAME``; several
``--checkpoint`` give the stage-1 / ACMR / ACMR-vid rows), then the last checkpoint tuned on the
video without the invariance losses (texture_invariance, base_invariance and part weights 0) and
with all of them (:func:`vmr.adapt.adapt.adapt`, the adaptation settings of the options).

Metrics per row (:func:`score_predictions`):

- J, F (:func:`vmr.eval.video.video_report`): the meshes' hard silhouettes (pixel centres inside a
  projected face, :func:`vmr.adapt.outputs.rendered_silhouettes`) against the masks; at the full
  frame when full-frame masks exist (real videos: the DAVIS protocol, F's tolerance
  ceil(0.008 x diagonal)), else at the S x S crop (rendered videos: their masks are crops). The
  headline is the "interpolation" group: frames whose index is 2 modulo ``withhold_masks_every``,
  whose masks no row trained on (the untuned rows are scored on the same frames, so the rows
  compare); "all" frames are reported too.
- PCK@0.1 (:func:`vmr.eval.keypoints.pck_at`) where the video has keypoints and the model defines them.
- Chamfer (:func:`vmr.eval.chamfer.chamfer_distance`, ``vmr evaluate``'s protocol) against the
  ground-truth meshes on the video's evaluation frames (every 10th frame of ``vmr data video``),
  where the video has them: the means of ``pred_to_gt`` and ``symmetric``.
- Consistency (:func:`vmr.eval.video.consistency_report`): frame-to-frame camera change in
  full-frame pixels and the second difference of the vertices, next to the ground truth's own
  (a rendered video's cameras and meshes) where it exists.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vmr.data.crop import CropRecord
from vmr.eval import video as vv
from vmr.eval.chamfer import ChamferProtocol, chamfer_distance
from vmr.eval.keypoints import pck_at
from vmr.io.jsonsafe import json_safe

from .config import AdaptConfig, AdaptWeights, with_overrides

#: The invariance losses that the "tuned without invariance" row switches off (Table 2).
INVARIANCE_LOSSES = ("texture_invariance", "base_invariance", "part")


@dataclass
class VideoTruth:
    """What a video's predictions are scored against (CPU).

    masks (N, S, S) bool crop masks; boxes (N, 4) float64 crop boxes; frame_indices N ints;
    keypoints (N, K, 3) float32 (x, y NDC of the crop, visible) and has_keypoints (N,) bool, or None;
    full_masks: N (H, W) bool full-frame masks or None; gt_verts (N, V', 3), gt_faces (F', 3) the
    ground-truth meshes or None; gt_cam (N, 7) ground-truth weak-perspective cameras (s, t_x, t_y,
    q_w..q_z, crop NDC) or None; chamfer_frames: positions scored by Chamfer.
    """

    masks: torch.Tensor
    boxes: np.ndarray
    frame_indices: list[int]
    keypoints: torch.Tensor | None = None
    has_keypoints: torch.Tensor | None = None
    full_masks: list[np.ndarray] | None = None
    gt_verts: np.ndarray | None = None
    gt_faces: np.ndarray | None = None
    gt_cam: np.ndarray | None = None
    chamfer_frames: tuple[int, ...] = ()

    def __len__(self) -> int:
        return int(self.masks.shape[0])


def rendered_truth(root) -> VideoTruth:
    """The :class:`VideoTruth` of a rendered ground-truth video (``vmr data video``): its crop masks,
    keypoints, cameras and meshes; Chamfer on its ``eval_frames``."""
    from vmr.data import RenderedVideo

    reader = RenderedVideo(root, ground_truth=True, load_mesh=False)
    items = [reader[i] for i in range(len(reader))]
    verts, faces = reader.meshes()
    cam = np.stack([np.concatenate([np.atleast_1d(it["gt_wp_scale"].numpy()), it["gt_wp_translation"].numpy(),
                                    it["gt_wp_quaternion"].numpy()]) for it in items]).astype(np.float64)  # fmt: skip
    truth = items_truth(items)
    return dataclasses.replace(truth, gt_verts=verts, gt_faces=faces, gt_cam=cam,
                               chamfer_frames=tuple(i for i in reader.eval_frames if i < len(items)))  # fmt: skip


def items_truth(items, full_masks=None) -> VideoTruth:
    """The :class:`VideoTruth` of a video's :class:`vmr.data.types.DatasetItem` s (masks, boxes,
    keypoints) and, optionally, its N full-frame masks; no ground-truth geometry."""
    items = [items[i] for i in range(len(items))]
    if not items:
        raise ValueError("items: the video has no frame")
    s = int(items[0]["image"].shape[-1])
    masks = torch.stack([it["mask"].reshape(s, s) > 0.5 for it in items])
    boxes = np.stack([it["crop_box"].double().numpy() for it in items])
    indices = [int(it.get("frame_index", p)) for p, it in enumerate(items)]
    kp = torch.stack([it["keypoints"].float() for it in items]) if "keypoints" in items[0] else None
    has = torch.tensor([bool(it.get("has_keypoints", False)) for it in items])
    full = None if full_masks is None else [np.asarray(m, dtype=bool) for m in full_masks]
    if full is not None and len(full) != len(items):
        raise ValueError(f"full_masks: {len(full)} masks for {len(items)} frames")
    return VideoTruth(masks, boxes, indices, kp, has, full)


def withheld_positions(truth: VideoTruth, every: int) -> list[int]:
    """Positions of the frames whose index is 2 modulo ``every`` (none when ``every`` is 0)."""
    cfg = AdaptConfig(withhold_masks_every=every)
    return [p for p, f in enumerate(truth.frame_indices) if cfg.is_withheld(f)]


def _full_frame(sil: torch.Tensor, truth: VideoTruth) -> np.ndarray:
    """(N, S, S) crop silhouettes -> (N, H, W) bool pasted back through each crop box."""
    out = []
    for i in range(sil.shape[0]):
        h, w = truth.full_masks[i].shape
        rec = CropRecord(tuple(float(v) for v in truth.boxes[i]), int(sil.shape[-1]), (h, w))
        out.append(rec.uncrop_mask(sil[i].numpy()))
    return np.stack(out)


def _none_if_nan(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def keypoint_pck(model, preds, truth: VideoTruth, z_offset: float, alpha: float = 0.1) -> dict:
    """PCK@alpha of the model's keypoints on each predicted mesh, projected by its camera.

    preds: :class:`vmr.adapt.adapt.FramePredictions` (verts (N, V, 3), cam (N, 7)). Returns
    {"pck": float or None, "note"}: None where the video has no keypoints or the model defines none.
    """
    if truth.keypoints is None or not bool(truth.has_keypoints.any()) or truth.keypoints.shape[1] == 0:
        return {"pck": None, "note": "the video has no keypoint annotations"}
    if model.keypoint_source == "none":
        return {"pck": None, "note": "the model defines no keypoints"}
    with torch.no_grad():
        pts, defined = model.keypoints3d(preds.verts.to(model.template_vertices))
        proj = preds.camera(z_offset).transform(pts.float())[..., :2].cpu()
    kp = truth.keypoints
    if proj.shape[1] != kp.shape[1]:
        return {"pck": None, "note": f"the model has {proj.shape[1]} keypoints, the video {kp.shape[1]}"}
    visible = (kp[..., 2] > 0.5) & truth.has_keypoints[:, None] & defined.cpu()[None]
    r = pck_at(proj, kp[..., :2], visible, truth.masks, alpha)
    return {"pck": r["pck"], "note": f"PCK@{alpha} ({int(visible.any(0).sum())} keypoints visible somewhere)"}


def mesh_chamfer(verts: torch.Tensor, faces: torch.Tensor, truth: VideoTruth,
                 protocol: ChamferProtocol | None = None) -> dict:  # fmt: skip
    """Chamfer of predicted meshes verts (N, V, 3) (faces (F, 3)) against the ground truth on
    ``truth.chamfer_frames``: {"pred_to_gt", "symmetric": means (None without ground truth), "frames",
    "per_frame": [{frame, pred_to_gt, gt_to_pred, symmetric}]}."""
    if truth.gt_verts is None or not truth.chamfer_frames:
        return {"pred_to_gt": None, "symmetric": None, "frames": [], "per_frame": []}
    rows = []
    f = faces.cpu().numpy()
    for p in truth.chamfer_frames:
        r = chamfer_distance(verts[p].cpu().numpy(), f, truth.gt_verts[p], truth.gt_faces, protocol).to_dict()
        rows.append({"frame": int(p), **r})
    return {"pred_to_gt": float(np.mean([r["pred_to_gt"] for r in rows])),
            "symmetric": float(np.mean([r["symmetric"] for r in rows])), "frames": list(truth.chamfer_frames),
            "per_frame": rows}  # fmt: skip


def score_predictions(model, preds, truth: VideoTruth, withheld: list[int], renderer: str, z_offset: float,
                      trained_on_masks: bool, protocol: ChamferProtocol | None = None, device="cpu") -> dict:  # fmt: skip
    """Every metric of the module docstring for one row's per-frame predictions.

    Args:
        model: the :class:`vmr.model.CategoryModel` (faces, keypoint definitions; not run).
        preds: :class:`vmr.adapt.adapt.FramePredictions` of the N frames (all set).
        truth: the video's :class:`VideoTruth`.
        withheld: positions whose masks the row never trained on (the interpolation frames).
        renderer: the silhouettes' backend; z_offset: the cameras' depth offset.
        trained_on_masks: whether the row trained on the other frames' masks (labels the group).
        protocol: the Chamfer protocol (default ``ChamferProtocol()``).
        device: where the silhouettes are rendered (the renderer's device; metrics are computed on the CPU).

    Returns:
        {"J", "F": the interpolation means (all frames when none is withheld), "J_all", "F_all",
         "jf_frame": "full frame" | "crop", "pck", "pck_note", "chamfer": :func:`mesh_chamfer`,
         "consistency": :func:`vmr.eval.video.consistency_report`, "report": the J/F report}.
    """
    from .outputs import rendered_silhouettes

    if not bool(preds.done.all()):
        raise ValueError(f"preds: {int((~preds.done).sum())} of {len(truth)} frames have no prediction")
    faces = model.faces.cpu()
    sil = rendered_silhouettes(preds, faces, int(truth.masks.shape[-1]), renderer, z_offset, device)
    if truth.full_masks is not None:
        pred, gt, where = _full_frame(sil, truth), np.stack(truth.full_masks), "full frame"
    else:
        pred, gt, where = sil.numpy(), truth.masks.numpy(), "crop"
    report = vv.video_report(pred, gt, withheld, trained_on_masks=trained_on_masks)
    pck = keypoint_pck(model, preds, truth, z_offset)
    consistency = vv.consistency_report(preds.cam, truth.boxes, preds.verts, gt_camera=truth.gt_cam,
                                        gt_verts=truth.gt_verts)  # fmt: skip
    return {"J": report["J"], "F": report["F"], "J_all": report["groups"]["all"]["J"],
            "F_all": report["groups"]["all"]["F"], "jf_frame": where, "jf_protocol": report["protocol"],
            "pck": pck["pck"], "pck_note": pck["note"], "chamfer": mesh_chamfer(preds.verts, faces, truth, protocol),
            "consistency": consistency, "report": report}  # fmt: skip


# ------------------------------------------------------------------------------ Table 2


def untuned_predictions(model, images: torch.Tensor, device="cpu"):
    """:class:`vmr.adapt.adapt.FramePredictions` of the model per frame (eval mode, no offset) for
    images (N, 3, S, S)."""
    from .adapt import FramePredictions, predict_frames

    out = FramePredictions.empty(images.shape[0], model)
    predict_frames(model.to(device), images, range(images.shape[0]), None, torch.device(device), out)
    return out


def score_before_after(model, result, truth: VideoTruth, protocol: ChamferProtocol | None = None) -> dict:
    """{"before", "after"}: :func:`score_predictions` of an adaptation ``result``'s untuned and adapted
    predictions (withheld frames from ``result.config``; the "after" row trained on the masks)."""
    withheld = withheld_positions(truth, result.config.withhold_masks_every)
    return {stage: score_predictions(model, preds, truth, withheld, result.renderer, result.z_offset,
                                     stage == "after", protocol, result.config.device)
            for stage, preds in (("before", result.before), ("after", result.after))}  # fmt: skip


def with_anchor(config: AdaptConfig, weight: float) -> AdaptConfig:
    """``config`` with the coefficient anchor's weight set to ``weight`` (0: the paper's losses)."""
    return dataclasses.replace(config, weights=dataclasses.replace(config.weights, coefficient_anchor=weight))


def without_invariance(config: AdaptConfig) -> AdaptConfig:
    """``config`` with the invariance losses (:data:`INVARIANCE_LOSSES`) switched off."""
    return dataclasses.replace(config, weights=dataclasses.replace(config.weights, **dict.fromkeys(INVARIANCE_LOSSES,
                                                                                                   0.0)))  # fmt: skip


def evaluate_video(models: list[tuple[str, object]], items, truth: VideoTruth, config: AdaptConfig, out,
                   protocol: ChamferProtocol | None = None, progress: bool = True, names=None,
                   tune: bool = True, anchor: float = 0.0, extra: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """The Table 2 rows for one video.

    Args:
        models: [(label, CategoryModel)]: each gets an untuned row; the last one is also tuned
            (twice, on copies: without the invariance losses, and with all of them) unless not ``tune``;
            ``anchor`` > 0 adds a third tuned row, all losses plus :mod:`vmr.adapt.anchor` at that
            weight (not the paper's; the first two rows never have it); each ``extra`` spec (what
            :func:`vmr.adapt.config.with_overrides` takes, e.g. "arap=0") adds a row tuned with all
            losses so changed.
        items: the video's items (what :func:`vmr.adapt.adapt.adapt` takes; no ground truth).
        truth: its :class:`VideoTruth`; config: the adaptation settings; out: a folder for the
            adaptation checkpoints (``out/tuned_*``).

    Returns {"rows": [{"row", "model", "tuned", "seconds", **score_predictions(...)}], "config",
    "anchor": the anchor row's weight (0: no such row), "withheld": positions}.
    """
    from .adapt import VideoFrames, adapt

    if not models:
        raise ValueError("models: at least one checkpoint is needed")
    if not (isinstance(anchor, (int, float)) and math.isfinite(anchor) and anchor >= 0):
        raise ValueError(f"anchor={anchor!r}: expected a finite number >= 0 (the coefficient anchor's weight)")
    from renderers.auto import resolve

    config = config.resolved()
    paper = with_anchor(config, 0.0)
    changed = [(spec, with_overrides(paper, spec)) for spec in extra]  # a bad spec fails before any work
    renderer = resolve(config.renderer, config.device)  # the untuned rows' silhouettes: "auto" named
    withheld = withheld_positions(truth, config.withhold_masks_every)
    frames = VideoFrames.from_items(items, names)
    rows = []
    for label, model in models:
        t0 = time.time()
        preds = untuned_predictions(model, frames.images, config.device)
        row = score_predictions(model.cpu(), preds, truth, withheld, renderer, float(model.z_offset), False,
                                protocol, config.device)  # fmt: skip
        rows.append({"row": f"{label}, per frame (no tuning)", "model": label, "tuned": "no",
                     "seconds": time.time() - t0, **row})  # fmt: skip
    label, base = models[-1]
    variants = [("tuned without invariance losses", "no invariance", without_invariance(paper)),
                ("tuned with all losses", "all", paper)]  # fmt: skip
    if anchor > 0:
        title = f"tuned with all losses + coefficient anchor {anchor:g}"
        variants.append((title, "anchor", with_anchor(config, anchor)))
    variants += [(f"tuned with all losses + {spec}", f"extra {i}", cfg) for i, (spec, cfg) in enumerate(changed)]
    for title, key, cfg in variants if tune else ():
        model = copy.deepcopy(base)
        t0 = time.time()
        result = adapt(model, items, cfg, Path(out) / f"tuned_{key.replace(' ', '_')}", progress=progress,
                       names=names, write=False)  # fmt: skip
        row = score_predictions(model.cpu(), result.after, truth, withheld, result.renderer, result.z_offset, True,
                                protocol, config.device)  # fmt: skip
        rows.append({"row": f"{label}, {title}", "model": label, "tuned": key, "seconds": time.time() - t0,
                     "renderer": result.renderer, "part_loss": result.part_loss, **row})  # fmt: skip
    return {"rows": rows, "config": config.to_dict(), "anchor": anchor, "withheld": withheld}


def _cell(v, fmt="{:.4g}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


TABLE_COLUMNS = (
    ("J (withheld)", lambda r: r["J"]),
    ("F (withheld)", lambda r: r["F"]),
    ("J (all)", lambda r: r["J_all"]),
    ("PCK@0.1", lambda r: r["pck"]),
    ("Chamfer pred->GT", lambda r: r["chamfer"]["pred_to_gt"]),
    ("Chamfer sym.", lambda r: r["chamfer"]["symmetric"]),
    ("2nd diff. verts", lambda r: r["consistency"]["pred"]["second_difference"]),
    ("cam. rot. change (deg)", lambda r: r["consistency"]["pred"]["rotation_deg"]),
    ("cam. transl. change (px)", lambda r: r["consistency"]["pred"]["translation_px"]),
)


def markdown_table(result: dict) -> str:
    """The rows of :func:`evaluate_video` as a Markdown table (a ground-truth row for consistency where known)."""
    head = "| row | " + " | ".join(c for c, _ in TABLE_COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(TABLE_COLUMNS) + 1)]
    for r in result["rows"]:
        lines.append(f"| {r['row']} | " + " | ".join(_cell(_none_if_nan(f(r))) for _, f in TABLE_COLUMNS) + " |")
    gt = result["rows"][0]["consistency"].get("gt") if result["rows"] else None
    if gt:
        keys = {"2nd diff. verts": "second_difference", "cam. rot. change (deg)": "rotation_deg",
                "cam. transl. change (px)": "translation_px"}  # fmt: skip
        lines.append("| ground truth's own motion | " + " | ".join(
            _cell(_none_if_nan(gt.get(keys[c]))) if c in keys else "" for c, _ in TABLE_COLUMNS) + " |")  # fmt: skip
    return "\n".join(lines)


# ------------------------------------------------------------------------------ the command


def parse_checkpoint(text: str) -> tuple[str, str]:
    """``NAME=PATH`` -> (NAME, PATH); a bare PATH is labelled by its file stem."""
    if "=" in text:
        name, path = text.split("=", 1)
        if not name.strip() or not path.strip():
            raise ValueError(f"--checkpoint {text!r}: expected NAME=PATH or PATH")
        return name.strip(), path.strip()
    return Path(text).stem, text


def add_evaluate_video_command(sub) -> argparse.ArgumentParser:
    """Register ``evaluate-video`` on the ``vmr`` command's subparsers."""
    from vmr.model.predict import CATEGORIES

    defaults = AdaptConfig()
    sp = sub.add_parser("evaluate-video", help="Table 2 of Li et al. 2020 on one video: untuned and tuned rows",
                        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    which = sp.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", action="append", default=None,
                       help="model file, NAME=PATH; repeat for several untuned rows (the last one is tuned)")
    which.add_argument("--category", choices=CATEGORIES, default=None, help="use the shipped models/{category}.pt")
    sp.add_argument("--video", required=True, help="rendered ground-truth video, video file or frame folder")
    sp.add_argument("--masks", default=None, help="folder of per-frame mask PNGs (real videos)")
    sp.add_argument("--out", default=None, help="folder for table.md, evaluate_video.json and the checkpoints")
    sp.add_argument("--renderer", default="auto", help="renderer backend (auto: the fastest available)")
    sp.add_argument("--device", default="cpu", help="cpu or cuda")
    sp.add_argument("--image-size", type=int, default=None, help="crop size S (default: the model's)")
    sp.add_argument("--window", type=int, default=defaults.window_size, help="frames per window N_w")
    sp.add_argument("--stride", type=int, default=defaults.stride, help="window stride N_s")
    sp.add_argument("--iterations", type=int, default=defaults.iterations, help="iterations per window N_t")
    sp.add_argument("--batch-size", type=int, default=None, help="frames per iteration (default 8 cpu, 16 cuda)")
    sp.add_argument("--withhold-masks-every", type=int, default=defaults.withhold_masks_every,
                    help="withhold the masks of frames whose index is 2 modulo this (0: none)")  # fmt: skip
    sp.add_argument("--chamfer-points", type=int, default=ChamferProtocol().num_points, help="points per mesh")
    sp.add_argument("--no-tuning", action="store_true", help="only the untuned rows")
    sp.add_argument("--coefficient-anchor", type=float, default=0.0,
                    help="also a row tuned with the coefficient anchor at this weight (not the paper's; 0: no such row)")
    sp.add_argument("--also", action="append", default=[], metavar="SPEC",
                    help="also a row tuned with all losses changed by SPEC, NAME=VALUE pairs such as "
                         "'arap=0,deform_lr_scale=10' (loss weights and settings; repeatable)")  # fmt: skip
    sp.add_argument("--quiet", action="store_true", help="no progress bars")
    sp.set_defaults(func=cmd_evaluate_video)
    return sp


def open_for_scoring(video, masks, size: int):
    """(items for adaptation, :class:`VideoTruth`, names) of ``--video`` / ``--masks``: a rendered
    video with its ground truth, else a real video (``vmr.adapt.cli.open_video``) with its masks."""
    from .cli import open_video

    video = Path(video)
    index = video / "index.json"
    if video.is_dir() and index.is_file() and json.loads(index.read_text()).get("kind") == "video":
        items, _, _ = open_video(video, masks, size)
        return items, rendered_truth(video), None
    items, names, full = open_video(video, masks, size)
    return items, items_truth(items, full), names


def cmd_evaluate_video(args) -> int:
    """Bad input raises ValueError / FileNotFoundError naming the option (printed by ``vmr.cli.main``)."""
    from vmr.model.predict import DEFAULT_IMAGE_SIZE, load_predictor_model, resolve_model_path

    specs = [parse_checkpoint(c) for c in args.checkpoint] if args.checkpoint else [(args.category, None)]
    labels = [s[0] for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"--checkpoint: labels {labels} repeat; name them NAME=PATH")
    models = []
    for label, path in specs:
        p = resolve_model_path(path, None) if path is not None else resolve_model_path(None, args.category)
        models.append((label, load_predictor_model(p, "cpu")))
    meta = getattr(models[-1][1], "meta", {}) or {}
    size = int(args.image_size or meta.get("image_size") or DEFAULT_IMAGE_SIZE)
    items, truth, names = open_for_scoring(args.video, args.masks, size)
    config = AdaptConfig(window_size=args.window, stride=args.stride, iterations=args.iterations,
                         batch_size=args.batch_size, withhold_masks_every=args.withhold_masks_every,
                         renderer=args.renderer, device=args.device, weights=AdaptWeights())  # fmt: skip
    out = Path(args.out) if args.out else Path(args.video).with_name(Path(args.video).name + ".evaluate_video")
    out.mkdir(parents=True, exist_ok=True)
    result = evaluate_video(models, items, truth, config, out, ChamferProtocol(num_points=args.chamfer_points),
                            progress=not args.quiet, names=names, tune=not args.no_tuning,
                            anchor=args.coefficient_anchor, extra=tuple(args.also))  # fmt: skip
    table = markdown_table(result)
    result.update(video=str(args.video), image_size=size, table=table)
    (out / "table.md").write_text(table + "\n")
    (out / "evaluate_video.json").write_text(json.dumps(json_safe(result), indent=1))
    print(table)
    print(f"wrote {out / 'table.md'} and {out / 'evaluate_video.json'}")
    return 0
