"""``vmr train-segmenter --data DIR[,DIR...] --out FILE [--steps 500] [--device cpu]``."""

from __future__ import annotations

import argparse


def add_train_segmenter_command(sub) -> argparse.ArgumentParser:
    """Add ``train-segmenter`` to the ``vmr`` subparsers ``sub``; returns its parser."""
    sp = sub.add_parser("train-segmenter", help="train the small foreground segmenter on rendered collections")
    sp.add_argument("--data", required=True, help="collection folder(s), comma-separated (vmr data collection)")
    sp.add_argument("--out", required=True, help="checkpoint file to write (e.g. segmenter.pt)")
    sp.add_argument("--steps", type=int, default=500, help="Adam steps (default 500)")
    sp.add_argument("--batch", type=int, default=16, help="images per step (default 16)")
    sp.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    sp.add_argument("--size", type=int, default=64, help="training and inference resolution, px, multiple of 16")
    sp.add_argument("--save-every", type=int, default=100, help="checkpoint every N steps (default 100)")
    sp.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=cmd_train_segmenter)
    return sp


def cmd_train_segmenter(args) -> int:
    from .train import train_segmenter

    dirs = [d.strip() for d in args.data.split(",") if d.strip()]
    if not dirs:
        raise ValueError(f"--data {args.data!r}: expected one or more collection folders")
    summary = train_segmenter(dirs, args.out, steps=args.steps, batch=args.batch, lr=args.lr, device=args.device,
                              seed=args.seed, size=args.size, save_every=args.save_every,
                              progress=not args.quiet)  # fmt: skip
    if args.quiet:
        iou = summary["val_iou"]
        print(f"saved {summary['out']} (val IoU {'n/a' if iou is None else f'{iou:.4f}'})")
    return 0
