"""Contact sheet of a model on held-out images: rows of input | overlay | mesh from the side.

    python scripts/model_sheet.py MODEL COLLECTION --assets ro_me/flamingo --n 8 --out docs/bird_heldout.png

Runs ``vmr predict`` (``vmr.model.predict.predict_files``) on the first N test-split images of the
named assets (their masks crop them), then tiles each image's three views side by side and prints
each image's mask IoU.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from PIL import Image, ImageDraw

from vmr.model.predict import PredictConfig, predict_files


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("model")
    p.add_argument("collection")
    p.add_argument("--assets", default=None, help="comma-separated asset names (default: every test image)")
    p.add_argument("--split", default="test")
    p.add_argument("--n", type=int, default=8)
    p.add_argument("--tile", type=int, default=160)
    p.add_argument("--renderer", default="auto")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    root = Path(a.collection)
    index = json.loads((root / "index.json").read_text())
    wanted = set(a.assets.split(",")) if a.assets else None
    ids = [s["id"] for s in index["samples"] if s["split"] == a.split and (wanted is None or s["asset"] in wanted)]
    ids = ids[: a.n]
    if not ids:
        raise SystemExit(f"no {a.split} images of {a.assets or 'any asset'} in {root}")
    images = [str(root / "samples" / f"{i}.rgb.png") for i in ids]
    masks = [str(root / "samples" / f"{i}.mask.png") for i in ids]
    with tempfile.TemporaryDirectory() as tmp:
        results = predict_files(a.model, images, tmp, masks=masks, config=PredictConfig(renderer=a.renderer))
        t = a.tile
        sheet = Image.new("RGB", (3 * t, len(ids) * t), "white")
        draw = ImageDraw.Draw(sheet)
        ious = []
        for row, (image, res) in enumerate(zip(images, results)):
            stem = Path(image).stem
            views = [image, Path(tmp) / f"{stem}.overlay.png", Path(tmp) / f"{stem}.side.png"]
            for col, path in enumerate(views):
                sheet.paste(Image.open(path).convert("RGB").resize((t, t)), (col * t, row * t))
            iou = res.get("mask_iou")
            ious.append(iou)
            draw.text((3, row * t + 3), f"{ids[row]} IoU {iou:.2f}" if iou is not None else ids[row], fill=(255, 255, 255))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    sheet.save(a.out)
    valid = [x for x in ious if x is not None]
    print(f"wrote {a.out}: {len(ids)} images, mean mask IoU {sum(valid) / max(len(valid), 1):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
