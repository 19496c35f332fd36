"""``vmr adapt``: adapt a trained model to one video and write its outputs (:mod:`vmr.adapt.outputs`).

``vmr adapt [--checkpoint C | --category K] --video V --masks M --out DIR [--renderer auto] [--device cpu]
[--resume] [--no-<loss> ...]``

``--video``: a video file (frames read with OpenCV, masks matched in sorted order), a folder of
frame images (masks matched by file stem; DAVIS: ``JPEGImages/480p/SEQ`` finds
``Annotations/480p/SEQ`` when ``--masks`` is not given), or a rendered ground-truth video folder (``vmr data video``:
its own masks, no ground truth read). Frames are cropped by the project's one crop rule at the
model's input size. Output masks are named like the input frames (their file stems; the mask
files' stems for a video file).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from .config import (
    COEFFICIENT_ANCHOR_WEIGHT,
    LAPLACIAN_WEIGHT,
    LOSS_NAMES,
    PAPER_LAPLACIAN_WEIGHT,
    PAPER_LEARNING_RATE,
    AdaptConfig,
    AdaptWeights,
)

DEFAULTS = AdaptConfig()


def _flag(name: str) -> str:
    return "--no-" + name.replace("_", "-")


def add_adapt_command(sub) -> argparse.ArgumentParser:
    """Register ``adapt`` on the ``vmr`` command's subparsers."""
    sp = sub.add_parser("adapt", help="adapt a trained model to one video (online adaptation, Li et al. 2020)",
                        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sp.add_argument("--video", required=True, help="video file, frame folder (DAVIS layout included) or rendered video")
    sp.add_argument("--masks", default=None,
                    help="folder of mask PNGs, one per frame (needed for real videos; DAVIS frames find theirs)")
    sp.add_argument("--segmenter", default=None,
                    help="segmenter checkpoint (vmr train-segmenter) that makes the masks when --masks is not given")
    sp.add_argument("--skip-frames-without-mask", action="store_true",
                    help="drop frames whose mask is missing, empty or unreadable (listed in a warning) instead of "
                         "stopping at the first")
    sp.add_argument("--out", required=True, help="output folder (checkpoint and outputs)")
    sp.add_argument("--resume", action="store_true", help="continue the run in --out after its last finished window")
    add_adapt_options(sp)
    sp.set_defaults(func=cmd_adapt)
    return sp


def add_adapt_options(sp) -> None:
    """The model (``--checkpoint`` | ``--category``) and every adaptation option (shared with ``vmr adapt-many``)."""
    from vmr.model.predict import CATEGORIES

    which = sp.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", default=None, help="model file or training checkpoint")
    which.add_argument("--category", choices=CATEGORIES, default=None, help="use the shipped models/{category}.pt")
    sp.add_argument("--renderer", default="auto", help="renderer backend (auto: the fastest available)")
    sp.add_argument("--device", default="cpu", help="cpu or cuda")
    sp.add_argument("--image-size", type=int, default=None, help="crop size S (default: the model's)")
    sp.add_argument("--window", type=int, default=DEFAULTS.window_size, help="frames per window N_w")
    sp.add_argument("--stride", type=int, default=DEFAULTS.stride, help="window stride N_s")
    sp.add_argument("--iterations", type=int, default=DEFAULTS.iterations, help="iterations per window N_t")
    sp.add_argument("--batch-size", type=int, default=None, help="frames per iteration (default 8 on cpu, 16 on cuda)")
    sp.add_argument("--lr", type=float, default=DEFAULTS.lr,
                    help=f"Adam learning rate (the paper's: {PAPER_LEARNING_RATE}; the default is measured, see vmr.adapt.config)")
    sp.add_argument("--seed", type=int, default=DEFAULTS.seed, help="seed of the batches and pairs")
    sp.add_argument("--camera-hypotheses", type=int, default=DEFAULTS.camera_hypotheses,
                    help="azimuths tried on the first window (1: none)")  # fmt: skip
    sp.add_argument("--withhold-masks-every", type=int, default=DEFAULTS.withhold_masks_every,
                    help="withhold the masks of frames whose index is 2 modulo this (0: none)")  # fmt: skip
    sp.add_argument("--detach-base-invariance", action=argparse.BooleanOptionalAction,
                    default=DEFAULTS.detach_base_invariance,
                    help="detach the swapped-in base shape and the camera in the base-shape invariance loss "
                         "(--no-detach-base-invariance: the paper's loss)")  # fmt: skip
    sp.add_argument("--reset-adam", action="store_true", help="a fresh Adam state at every window")
    sp.add_argument("--camera-lr-scale", type=float, default=DEFAULTS.camera_lr_scale,
                    help="the camera head's learning rate is lr times this (1: the paper's; 0: frozen head)")
    sp.add_argument("--deform-lr-scale", type=float, default=DEFAULTS.deform_lr_scale,
                    help="the deformation (dV) head's learning rate is lr times this (1: the paper's; 0: frozen head)")
    sp.add_argument("--warmup-iterations", type=int, default=DEFAULTS.warmup_iterations,
                    help="ramp the lr linearly over the run's first N iterations (0: the paper's constant lr)")
    sp.add_argument("--blend-windows", action=argparse.BooleanOptionalAction, default=DEFAULTS.blend_windows,
                    help="cross-fade each window's reported frames from the previous window's prediction to its own "
                         "(--no-blend-windows: the last window's prediction alone)")  # fmt: skip
    sp.add_argument("--time-budget-minutes", type=float, default=None,
                    help="stop iterating once this much time has passed (the window under way ends early, later "
                         "windows only predict; metrics.json's time_budget says what was cut)")
    sp.add_argument("--laplacian-weight", type=float, default=LAPLACIAN_WEIGHT,
                    help=f"Laplacian weight (the paper's: {PAPER_LAPLACIAN_WEIGHT})")  # fmt: skip
    sp.add_argument("--coefficient-anchor", type=float, default=DEFAULTS.weights.coefficient_anchor,
                    help="weight of the anchor of each frame's basis coefficients to the untuned prediction (not "
                         f"the paper's: 0, off; {COEFFICIENT_ANCHOR_WEIGHT:g} measured best on the demo's video only; "
                         "vmr.adapt.anchor)")
    sp.add_argument("--anchor-radius", type=int, default=DEFAULTS.anchor_radius,
                    help="the anchor's target: the untuned coefficients averaged over frames n-r..n+r")
    for name in LOSS_NAMES:
        if name == "coefficient_anchor":
            continue  # off unless --coefficient-anchor turns it on
        sp.add_argument(_flag(name), dest=f"no_{name}", action="store_true", help=f"switch the {name} loss off")
    sp.add_argument("--fps", type=float, default=DEFAULTS.fps, help="frame rate of the MP4 and the GLB animation")
    sp.add_argument("--display-size", type=int, default=DEFAULTS.display_size, help="side of each MP4 panel")
    sp.add_argument("--quiet", action="store_true", help="no progress bars")


def config_from_args(args) -> AdaptConfig:
    """The :class:`AdaptConfig` of parsed arguments (ValueError naming a bad value's option)."""
    weights = dataclasses.replace(AdaptWeights(), laplacian=args.laplacian_weight,
                                  coefficient_anchor=args.coefficient_anchor)  # fmt: skip
    off = {name: 0.0 for name in LOSS_NAMES if getattr(args, f"no_{name}", False)}
    weights = dataclasses.replace(weights, **off)
    if not weights.active():
        raise ValueError("every loss is switched off (--no-...): nothing to optimise")
    return AdaptConfig(window_size=args.window, stride=args.stride, iterations=args.iterations, lr=args.lr,
                       batch_size=args.batch_size, seed=args.seed, weights=weights,
                       camera_hypotheses=args.camera_hypotheses, withhold_masks_every=args.withhold_masks_every,
                       detach_base_invariance=args.detach_base_invariance, carry_adam_state=not args.reset_adam,
                       camera_lr_scale=args.camera_lr_scale,
                       deform_lr_scale=args.deform_lr_scale, warmup_iterations=args.warmup_iterations,
                       anchor_radius=args.anchor_radius, blend_windows=args.blend_windows,
                       renderer=args.renderer, device=args.device, fps=args.fps,
                       display_size=args.display_size)  # fmt: skip


def davis_annotations(frames: Path) -> Path | None:
    """``ROOT/Annotations/RES/SEQ`` for DAVIS frames ``ROOT/JPEGImages/RES/SEQ`` when that folder exists, else None."""
    frames = Path(frames)
    if len(frames.parents) < 3 or frames.parents[1].name != "JPEGImages":
        return None
    masks = frames.parents[2] / "Annotations" / frames.parent.name / frames.name
    return masks if masks.is_dir() else None


def open_video(video, masks, size: int, segmenter=None, mask_dir=None, skip_unmasked: bool = False):
    """(items, names, full-frame masks or None) of ``--video`` / ``--masks`` (module docstring).

    ``skip_unmasked`` drops a real video's frames without a usable mask (:class:`vmr.data.RealVideo`'s
    ``on_error="skip"``); otherwise the first such frame is an error.

    Without masks (and no DAVIS annotations), ``segmenter`` (a ``vmr train-segmenter`` checkpoint)
    writes them into ``mask_dir``; those masks are predictions, so no ground-truth masks are returned.
    """
    from vmr.data import RealVideo, RenderedVideo
    from vmr.data.imageio import list_images

    video = Path(video)
    if not video.exists():
        raise FileNotFoundError(f"--video {video}: no such file or folder")
    index = video / "index.json"
    if video.is_dir() and index.is_file() and json.loads(index.read_text()).get("kind") == "video":
        if masks is not None:
            raise ValueError(f"--video {video} is a rendered video with its own masks: drop --masks")
        reader = RenderedVideo(video, ground_truth=False)
        if reader.index.get("size") != size:
            raise ValueError(f"--video {video} has {reader.index.get('size')} px crops but the model takes {size} px "
                             "(pass --image-size, or render the video at the model's size)")  # fmt: skip
        return reader, None, None
    if masks is None:
        masks = davis_annotations(video)
    predicted = False
    if masks is None:
        if segmenter is None:
            raise ValueError("--masks: a real video needs a folder of per-frame masks, or --segmenter FILE "
                             "(vmr train-segmenter)")  # fmt: skip
        from vmr.segment import load_segmenter, write_segmenter_masks

        masks = write_segmenter_masks(video, load_segmenter(segmenter), mask_dir)
        predicted = True
    if not Path(masks).is_dir():
        raise FileNotFoundError(f"--masks {masks}: no such folder")
    reader = RealVideo(video, masks, size=size, on_error="skip" if skip_unmasked else "raise",
                       skip_hint="--skip-frames-without-mask drops such frames")
    if video.is_dir():
        files = list_images(video)
        names = [files[i].stem for i in reader.frame_indices]
    else:
        stems = sorted(p.stem for p in Path(masks).glob("*.png"))
        names = [stems[i] for i in reader.frame_indices]
    gt = None if predicted else [reader.full_frame(i)[1] for i in range(len(reader))]
    return reader, names, gt


def cmd_adapt(args) -> int:
    """Bad input raises ValueError / FileNotFoundError with a one-line message (``vmr.cli.main``
    prints it as ``vmr adapt: error: ...`` and exits 2)."""
    from vmr.model.predict import DEFAULT_IMAGE_SIZE, load_predictor_model, resolve_model_path

    from .adapt import adapt

    config = config_from_args(args)
    path = resolve_model_path(args.checkpoint, args.category)
    if args.image_size is not None and args.image_size < 32:
        raise ValueError(f"--image-size {args.image_size}: expected >= 32")
    model = load_predictor_model(path, "cpu")
    size = int(args.image_size or (getattr(model, "meta", {}) or {}).get("image_size") or DEFAULT_IMAGE_SIZE)
    items, names, gt = open_video(args.video, args.masks, size, args.segmenter, Path(args.out) / "segmenter_masks",
                                  args.skip_frames_without_mask)
    out = Path(args.out)
    if out.exists() and (out / "adapt.ckpt.pt").exists() and not args.resume:
        raise FileExistsError(f"--out {out} holds an adaptation checkpoint: pass --resume to continue it, or "
                              "choose another folder")  # fmt: skip
    minutes = args.time_budget_minutes
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"--time-budget-minutes {minutes}: expected a number of minutes > 0")
    result = adapt(model, items, config, out, resume=args.resume, progress=not args.quiet, names=names, gt_masks=gt,
                   time_budget=None if minutes is None else 60.0 * minutes)  # fmt: skip
    print(f"adapted {len(result.frames)} frames in {result.seconds:.1f} s; outputs in {out}")
    return 0
