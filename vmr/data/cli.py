"""``vmr data ...`` commands and the contact-sheet helper.

The lead wires :func:`add_data_commands` into the ``vmr`` console script::

    sub = parser.add_subparsers(dest="command")
    add_data_commands(sub)
    args = parser.parse_args(); sys.exit(args.func(args))

Commands:

- ``vmr data collection --assets ro_me_birds --out DIR --n 64 --size 128 [--renderer mitsuba|fast]
  [--seed 0] [--hold-out flamingo,horse] [--background mixed|davis|davis-inpaint|solid|clutter|synthetic|natural|procedural|none|FOLDER]``
- ``vmr data video --asset ro_me/flamingo --out DIR [--frames 100] [--size 128] [--renderer ...]``
- ``vmr data contact-sheet DIR --out sheet.png [--max 64]``

``python -m vmr.data.cli data ...`` runs them without the console script.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from vmr.data.dataset import read_index
from vmr.data.imageio import read_mask, read_rgb


def _tile(rgb: np.ndarray, mask: np.ndarray | None, kps, size: int) -> np.ndarray:
    """(S, S, 3) uint8 with the mask outline (green) and keypoints (red: visible, blue ring: hidden)."""
    img = np.ascontiguousarray(rgb[..., :3])
    s0 = img.shape[0]
    scale = size / s0
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_NEAREST if scale >= 1 else cv2.INTER_AREA)
    if mask is not None:
        m = cv2.resize(mask.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (0, 255, 0), 1)
    for u, v, vis, present in kps:
        if not present:
            continue
        p = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
        if vis:
            cv2.circle(img, p, 2, (255, 0, 0), -1)
        else:
            cv2.circle(img, p, 2, (60, 120, 255), 1)
    return img


def _stored_keypoints(kp: dict) -> list[tuple[float, float, int, int]]:
    """A stored keypoint record -> [(u, v, visible, present)] in crop pixels."""
    return [(u, v, vi, pr) for (u, v), vi, pr in zip(kp["uv"], kp["visible"], kp["present"])]


def contact_sheet(directory, out_png, max_tiles: int = 64, tile: int = 128, columns: int | None = None) -> Path:
    """A grid of RGB tiles with mask outlines and keypoints of a collection or GT video folder.

    Collections show up to ``max_tiles`` samples (labelled asset / split); videos show
    ``max_tiles`` frames evenly spaced in time (labelled with the frame index).
    """
    d = Path(directory)
    index = read_index(d)
    tiles, labels = [], []
    if index.get("kind") == "collection":
        for s in index["samples"][:max_tiles]:
            stem = d / "samples" / s["id"]
            kps = _stored_keypoints(json.loads(Path(f"{stem}.json").read_text())["keypoints"])
            tiles.append(_tile(read_rgb(f"{stem}.rgb.png"), read_mask(f"{stem}.mask.png"), kps, tile))
            labels.append(f"{s['asset'].split('/')[-1]} {s['split']}")
    else:
        n = index["num_frames"]
        pick = np.unique(np.linspace(0, n - 1, min(max_tiles, n)).round().astype(int))
        ann = json.loads((d / "annotations.json").read_text())["frames"]
        for i in pick:
            kps = _stored_keypoints(ann[i]["keypoints"])
            tiles.append(_tile(read_rgb(d / "frames" / f"{i:05d}.png"), read_mask(d / "masks" / f"{i:05d}.png"),
                               kps, tile))  # fmt: skip
            labels.append(f"frame {i}")
    if not tiles:
        raise ValueError(f"{d} holds no samples")
    cols = columns or int(np.ceil(np.sqrt(len(tiles))))
    rows = int(np.ceil(len(tiles) / cols))
    sheet = np.full((rows * (tile + 12), cols * tile, 3), 255, np.uint8)
    for k, (t, lab) in enumerate(zip(tiles, labels)):
        r, c = divmod(k, cols)
        y = r * (tile + 12)
        sheet[y : y + tile, c * tile : (c + 1) * tile] = t
        cv2.putText(sheet, lab[:24], (c * tile + 2, y + tile + 10), cv2.FONT_HERSHEY_PLAIN, 0.7, (0, 0, 0), 1)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(sheet).save(out)
    return out


# ---------------------------------------------------------------------------------------------
# argparse


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def _view_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--size", type=int, default=128, help="crop side S in pixels (default 128)")
    p.add_argument("--renderer", choices=("fast", "mitsuba"), default="mitsuba",
                   help="mitsuba: path tracer, 32 spp (default); fast: z-buffer + Lambert, 2x supersampled")
    p.add_argument("--spp", type=int, default=32, help="Mitsuba samples per pixel (default 32)")
    p.add_argument("--zbuffer", default="auto", help="z-buffer backend: auto|torch|warp|drjit (default auto)")
    p.add_argument("--background", default="mixed",
                   help="mixed|davis|davis-inpaint|solid|clutter|synthetic|natural|procedural|none or a folder of "
                        "images (no photographs: synthetic = clutter 70 %%, gradients 30 %%; natural = 1/f textures "
                        "at photographic saturation; procedural = natural 60 %%, clutter 30 %%, gradients 10 %%); a DAVIS kind may leave "
                        "sequences out: mixed:exclude=camel,dog (default mixed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-root", default=None,
                   help="asset / DAVIS data folder (default: $VMR_DATA, else ../shared/data next to the project)")
    p.add_argument("--padding", type=float, default=0.15, help="crop padding fraction each side (default 0.15)")


def cmd_collection(args) -> int:
    from vmr.data.collection import CollectionConfig, write_collection

    fr = tuple(float(v) for v in _csv(args.split_fractions))
    if len(fr) != 3:
        raise SystemExit(f"--split-fractions {args.split_fractions!r}: expected three numbers")
    cfg = CollectionConfig(assets=_csv(args.assets), n=args.n, size=args.size, renderer=args.renderer, spp=args.spp,
                           zbuffer=args.zbuffer, background=args.background, seed=args.seed,
                           hold_out=_csv(args.hold_out or ""), split_fractions=fr, padding=args.padding)  # fmt: skip
    t0 = time.time()
    index = write_collection(cfg, args.out, data_root=args.data_root, overwrite=args.overwrite)
    counts = {k: len(v) for k, v in index["splits"].items()}
    print(f"wrote {len(index['samples'])} samples ({index['rendered_now']} rendered now) to {args.out} "
          f"in {time.time() - t0:.1f} s; splits {counts}")  # fmt: skip
    if args.sheet:
        print("contact sheet:", contact_sheet(args.out, Path(args.out) / "contact_sheet.png"))
    return 0


def cmd_video(args) -> int:
    from vmr.data.video import VideoConfig, write_video

    cfg = VideoConfig(asset=args.asset, frames=args.frames, size=args.size, renderer=args.renderer, spp=args.spp,
                      zbuffer=args.zbuffer, background=args.background, seed=args.seed, fps=args.fps,
                      padding=args.padding, eval_every=args.eval_every)  # fmt: skip
    t0 = time.time()
    index = write_video(cfg, args.out, data_root=args.data_root, mp4=not args.no_mp4)
    print(f"wrote {index['num_frames']} frames of {args.asset} to {args.out} in {time.time() - t0:.1f} s")
    if args.sheet:
        print("contact sheet:", contact_sheet(args.out, Path(args.out) / "contact_sheet.png", max_tiles=40))
    return 0


def cmd_contact_sheet(args) -> int:
    print(contact_sheet(args.dir, args.out, max_tiles=args.max))
    return 0


def add_data_commands(subparsers) -> argparse.ArgumentParser:
    """Add ``data collection``, ``data video`` and ``data contact-sheet`` to an argparse subparsers object.

    Each leaf parser sets ``func`` (args -> exit code).
    """
    data = subparsers.add_parser("data", help="make rendered collections / GT videos, contact sheets")
    sub = data.add_subparsers(dest="data_command", required=True)

    c = sub.add_parser("collection", help="render a single-view image collection with masks + keypoints")
    c.add_argument("--assets", required=True,
                   help="comma-separated asset names or groups (ro_me_birds, ro_me_quadrupeds, quaternius, "
                        "procedural_birds = procedural/bird@1..8, procedural_quadrupeds = procedural/quadruped@1..8, "
                        "procedural_waders = procedural/wader@1..8: long-necked, long-legged birds). "
                        "procedural/bird@N (procedural/quadruped@N) is the procedural bird (quadruped) of seed N "
                        "(a range: procedural/bird@1..8); seed 0 (procedural/bird) is reserved for vmr demo")
    c.add_argument("--n", type=int, default=64, help="number of samples (default 64)")
    c.add_argument("--hold-out", default="",
                   help="animals held out entirely (test only) by bare name, e.g. flamingo,horse, bird@3 or "
                        "quadruped@3")
    c.add_argument("--split-fractions", default="0.8,0.1,0.1", help="train,val,test probabilities")
    c.add_argument("--overwrite", action="store_true", help="reuse --out even if made with another config")
    c.add_argument("--sheet", action="store_true", help="also write DIR/contact_sheet.png")
    _view_args(c)
    c.set_defaults(func=cmd_collection)

    v = sub.add_parser("video", help="render a ground-truth video of one animal")
    v.add_argument("--asset", required=True, help="asset name, e.g. ro_me/flamingo")
    v.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    v.add_argument("--fps", type=float, default=25.0, help="frame rate of the MP4 (default 25)")
    v.add_argument("--eval-every", type=int, default=10, help="frames between Chamfer evaluation frames (default 10)")
    v.add_argument("--no-mp4", action="store_true", help="skip the MP4")
    v.add_argument("--sheet", action="store_true", help="also write DIR/contact_sheet.png")
    _view_args(v)
    v.set_defaults(func=cmd_video)

    s = sub.add_parser("contact-sheet", help="grid of RGB with mask outline and keypoints")
    s.add_argument("dir")
    s.add_argument("--out", required=True)
    s.add_argument("--max", type=int, default=64, help="at most this many tiles (default 64)")
    s.set_defaults(func=cmd_contact_sheet)
    return data


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vmr.data.cli")
    add_data_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
