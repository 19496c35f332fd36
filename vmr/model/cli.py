"""Command-line entry points of the reconstruction model: ``vmr train``, ``vmr curves``, ``vmr predict``, ``vmr evaluate``."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from vmr.runtime import positive_int


def _uv_size(text: str) -> tuple[int, int]:
    parts = [p for p in text.lower().replace("x", ",").split(",") if p]
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected H,W (multiples of 32), got {text!r}") from None
    return h, w


_uv_size.__name__ = "uv size"


def _step_schedule(text: str) -> tuple[tuple[float, float], ...]:
    """"0.8:0.333,0.95:0.1" -> ((0.8, 0.333), (0.95, 0.1)); "" or "none" -> () (a constant rate)."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple((float(f), float(x)) for f, x in (item.split(":") for item in text.split(",")))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FRACTION:FACTOR[,FRACTION:FACTOR...], got {text!r}") from None


_step_schedule.__name__ = "step schedule"

# TrainConfig fields settable from the command line (flag name = field name with dashes)
_TRAIN_FLAGS = {
    "renderer": (str, "renderer backend (auto: the fastest available for the device)"),
    "device": (str, "cpu or cuda"),
    "seed": (int, "random seed (data order, flips, initialisation)"),
    "batch_size": (int, "global batch size"),
    "lr": (float, "Adam learning rate"),
    "template_lr": (float, "Adam learning rate of the stage-1 template's vertices"),
    "lr_steps": (_step_schedule, "step schedule of the network's rate in each stage, FRACTION:FACTOR,...: from that "
                                 "fraction of the stage's steps on, the rate times FACTOR (e.g. 0.8:0.333)"),
    "sigma_steps": (_step_schedule, "step schedule of the silhouette sharpness sigma in stage 1, FRACTION:FACTOR,...:"
                                    " from that fraction on, sigma times FACTOR (e.g. 0.7:0.25); later stages keep "
                                    "the last factor"),
    "encoder": (str, "resnet18 | resnet50"),
    "norm": (str, "group (ACMR-vid) | batch (ACMR)"),
    "uv_size": (_uv_size, "texture-flow size H,W (multiples of 32)"),
    "texels_per_side": (int, "R: texels per face side of the rendered texture"),
    "num_bases": (int, "N_b shape bases from K-means after stage 1"),
    "bases_from": (str, "images (K-means of every training image's mesh, the paper's) | identities (of each "
                        "animal's mean mesh, from the collection's identity labels)"),
    "stage1_steps": (int, "stage-1 steps"),
    "stage2_steps": (int, "stage-2 steps (warm-up included)"),
    "save_every": (int, "checkpoint every N steps"),
    "val_every": (int, "validate every N steps"),
    "val_images": (int, "validation images"),
    "limit_images": (int, "use at most N training images"),
    "supervision": (str, "keypoints (the ACMR chain) | self (UMR's stage 1: no keypoints, no SfM, no bases)"),
    "template_update_epochs": (int, "self-supervised: replace the template by the mean prediction every N epochs "
                                    "(0: never)"),
    "init_model": (str, "a model file stage 2 starts from (with --stages stage2): a stage-1 model goes "
                        "through K-means, a stage-2 model is trained on"),
}


def add_train_arguments(sp: argparse.ArgumentParser) -> None:
    from .train import RESTART_RAMP, TrainConfig

    defaults = TrainConfig()
    sp.add_argument("--data", required=True, help="training collection folder (vmr data collection)")
    sp.add_argument("--out", required=True, help="output folder (checkpoints, logs, model files)")
    sp.add_argument("--config", default=None, help="JSON file of TrainConfig fields; flags override it")
    sp.add_argument("--stages", default=None, help="stages to run, comma-separated (default: the whole chain, "
                    "stage1,stage2; stage1 with --supervision self)")
    sp.add_argument("--resume", action="store_true", help="continue from OUT's checkpoints")
    sp.add_argument("--restart-from", default=None, metavar="FILE",
                    help="continue the weights of a model file or checkpoint (fp16 weights exported from a lost "
                         "run) from the stage and step they reached, with a fresh Adam state; later chunks "
                         "of the run use --resume")  # fmt: skip
    sp.add_argument("--restart-ramp", type=int, default=None, metavar="N",
                    help=f"after --restart-from, ramp the rate up over N steps (default {RESTART_RAMP})")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    for name, (kind, text) in _TRAIN_FLAGS.items():
        sp.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, default=None,
                        help=f"{text} (default {getattr(defaults, name)!r})")  # fmt: skip


def train_config_from_args(args):
    from .train import TrainConfig

    base = {}
    if args.config:
        path = Path(args.config)
        if not path.is_file():
            raise FileNotFoundError(f"--config {args.config!r}: no such file")
        try:
            base = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"--config {args.config!r}: not valid JSON ({exc})") from None
    cfg = TrainConfig.from_dict({**TrainConfig().to_dict(), **base, "data": args.data})
    overrides = {name: getattr(args, name) for name in _TRAIN_FLAGS if getattr(args, name) is not None}
    if "renderer" in overrides:
        overrides["objective"] = dataclasses.replace(cfg.objective, renderer=overrides["renderer"])
    return dataclasses.replace(cfg, **overrides)


def cmd_train(args) -> int:
    from .train import RESTART_RAMP, train

    cfg = train_config_from_args(args)
    stages = None if args.stages is None else tuple(s.strip() for s in args.stages.split(",") if s.strip())
    if args.restart_ramp is not None and args.restart_from is None:
        raise ValueError("--restart-ramp: only with --restart-from")
    ramp = RESTART_RAMP if args.restart_ramp is None else args.restart_ramp
    summary = train(cfg, args.out, stages=stages, resume=args.resume, progress=not args.quiet,
                    restart_from=args.restart_from, restart_ramp=ramp)  # fmt: skip
    print(json.dumps(summary["stages"], indent=2))
    print(f"outputs in {args.out}: " + ", ".join(sorted(p.name for p in Path(args.out).iterdir())))
    return 0


def cmd_curves(args) -> int:
    from .curves import plot_curves

    run = Path(args.run)
    log = run / "log.csv" if run.is_dir() else run
    png = Path(args.out) if args.out else log.with_name("curves.png")
    print(f"wrote {plot_curves(log, png, window=args.window)}")
    return 0


def add_model_commands(sub) -> None:
    """Register ``train`` and ``curves`` on the ``vmr`` command's subparsers."""
    sp = sub.add_parser("train", help="train the category reconstruction model (stage 1 -> bases -> stage 2)")
    add_train_arguments(sp)
    sp.set_defaults(func=cmd_train)

    sp = sub.add_parser("curves", help="draw a training run's log.csv (loss terms, validation, learning rate) as a PNG")
    sp.add_argument("run", help="a vmr train output folder, or its log.csv (a run still under way too)")
    sp.add_argument("--out", default=None, help="PNG to write (default: curves.png beside the log)")
    sp.add_argument("--window", type=positive_int, default=20, help="running mean over this many logged steps (1: none)")
    sp.set_defaults(func=cmd_curves)
