"""Contact sheet of procedural animals: per seed, the rest pose and a mid-stride frame from the
side (the animal's left side, so the head points to the image's left) and the rest pose from the
front, with keypoints.

    python scripts/procedural_sheet.py --kind quadruped --seeds 1..8 --out docs/procedural_quadrupeds.png
    python scripts/procedural_sheet.py --kind wader --seeds 1..8 --out docs/procedural_waders.png

Rendered with the data code's fast renderer (``vmr.data.render_fast``) at one scale for every
seed (the ground at the same height), so proportions compare across seeds. Keypoint dots: red the
animal's left, blue its right, yellow the midline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from vmr.data.collection import intrinsics, orbit_camera, project
from vmr.data.keypoints import keypoints_for
from vmr.data.registry import load_asset, procedural_name
from vmr.data.render_fast import Light, render_fast, surface_colors


def _view(mesh, verts, azimuth, tile, fov, centre, dist, kp_names, kp_idx):
    R, t = orbit_camera(azimuth, 5.0, dist, centre)
    K = intrinsics(fov, tile)
    colors = surface_colors({"vertex_colors": mesh.vertex_colors}, len(verts), len(mesh.faces))
    light = Light(direction=(0.5 if azimuth > 0 else -0.3, 1.0, 0.7), ambient=0.45, diffuse=0.6)
    out = render_fast(verts, mesh.faces, colors, K, R, t, tile, light, np.full((tile, tile, 3), 0.96, np.float32))
    img = Image.fromarray((out["rgb"] * 255 + 0.5).astype(np.uint8))
    draw = ImageDraw.Draw(img)
    uv, _ = project(verts[kp_idx], K, R, t)
    order = sorted(range(len(kp_names)), key=lambda k: (not kp_names[k].startswith("right"), kp_names[k]))
    for name, (u, v) in ((kp_names[k], uv[k]) for k in order):  # the right side first: the side view sees the left
        col = (220, 30, 30) if name.startswith("left") else (40, 80, 230) if name.startswith("right") else (250, 220, 0)
        draw.ellipse((u - 2.5, v - 2.5, u + 2.5, v + 2.5), fill=col, outline=(0, 0, 0))
    return img


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kind", default="quadruped")
    p.add_argument("--seeds", default="1..8", help="A..B or a comma-separated list")
    p.add_argument("--tile", type=int, default=240)
    p.add_argument("--frames", type=int, default=48)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    lo, sep, hi = a.seeds.partition("..")
    seeds = list(range(int(lo), int(hi) + 1)) if sep else [int(s) for s in a.seeds.split(",")]
    tile, fov, dist = a.tile, 20.0, 6.0
    # quadrupeds stand on y = 0 (one ground line for every seed); birds fly around the origin
    centre = np.array([0.0, 0.85, -0.1]) if a.kind == "quadruped" else np.array([0.0, -0.1, 0.0])
    motion = "mid-stride" if a.kind == "quadruped" else "mid-flap"
    views = [("rest, side", None, 90.0), (f"{motion}, side", a.frames / 8, 90.0), ("rest, front", None, 0.0)]
    sheet = Image.new("RGB", (len(seeds) * tile, len(views) * (tile + 14) + 4), "white")
    draw = ImageDraw.Draw(sheet)
    for c, seed in enumerate(seeds):
        mesh = load_asset(procedural_name(a.kind, seed), num_frames=a.frames)
        names, idx = keypoints_for(mesh)
        P = mesh.meta["params"]
        for r, (label, t, az) in enumerate(views):
            verts = mesh.vertices if t is None else mesh.frame(t)
            img = _view(mesh, verts, az, tile, fov, centre, dist, names, idx)
            y = r * (tile + 14)
            sheet.paste(img, (c * tile, y))
            text = f"seed {seed}: {label}"
            if r == 0 and a.kind == "quadruped":
                text += f", legs {P['leg_len'] / P['body_len']:.2f}"
            draw.text((c * tile + 3, y + tile + 1), text, fill=(0, 0, 0))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    sheet.save(a.out)
    print(f"wrote {a.out}: seeds {seeds[0]}..{seeds[-1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
