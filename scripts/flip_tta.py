"""Does averaging a prediction with its mirror image's help? A test-time diagnostic, never a score change.

    python scripts/flip_tta.py MODEL COLLECTION [--split test] [--renderer drjit] [--json F]

For every image of the split, the model predicts on the crop and on its horizontal flip. The flip's
prediction is mirrored back (camera: :meth:`WeakPerspectiveCamera.mirror`; shape:
:func:`vmr.model.template.mirror_vertices`) and averaged with the first: vertices (``shape``),
scale, translation and the sign-aligned, normalised quaternion (``camera``; only where the two
rotations are within ``--max-degrees``, else the first camera is kept), or both (``both``). Mask IoU
and PCK@0.1 are reported per group (seen, held out) as ``vmr evaluate`` computes them, with the
angle between the two predicted rotations. Only the input images are used: no mask or ground truth
enters the prediction.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np
import torch
import torch.nn.functional as F

from renderers.auto import resolve
from vmr.data import RenderedCollection
from vmr.eval.iou import mask_iou
from vmr.eval.keypoints import mask_box_side, mean_pck, pck_per_keypoint
from vmr.model.evaluate import held_out_assets
from vmr.model.io import load_model
from vmr.model.objective import Objective, ObjectiveConfig
from vmr.model.template import mirror_vertices

VARIANTS = ("plain", "shape", "camera", "both")


def averaged(rec, flipped, symmetry, shape: bool, camera: bool, max_degrees: float):
    """``rec`` with its vertices and / or camera averaged with the mirrored ``flipped`` prediction."""
    verts = 0.5 * (rec.verts + mirror_vertices(flipped.verts, symmetry)) if shape else rec.verts
    cam = rec.camera
    if camera:
        other = flipped.camera.mirror()
        q0, q1 = cam.quaternion, other.quaternion
        q1 = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -q1, q1)
        close = (q0 * q1).sum(-1, keepdim=True) > math.cos(math.radians(max_degrees) / 2)
        cam = dataclasses.replace(cam, quaternion=torch.where(close, F.normalize(q0 + q1, dim=-1), q0),
                                  scale=torch.where(close[:, 0], 0.5 * (cam.scale + other.scale), cam.scale),
                                  translation=torch.where(close, 0.5 * (cam.translation + other.translation),
                                                          cam.translation))  # fmt: skip
    return dataclasses.replace(rec, verts=verts, camera=cam)


@torch.no_grad()
def run(model, data, split: str, renderer: str, max_degrees: float, batch: int = 16) -> dict:
    reader = RenderedCollection(data, split=split, load_mesh=True)
    held = held_out_assets(reader)
    size = int(reader[0]["image"].shape[-1])
    objective = Objective(ObjectiveConfig(renderer=resolve(renderer, torch.device("cpu"))), model, size, "cpu")
    symmetry = model.current_symmetry()
    ious = {v: [] for v in VARIANTS}
    kps = {v: [] for v in VARIANTS}
    held_flags, degrees = [], []
    for start in range(0, len(reader), batch):
        items = [reader[i] for i in range(start, min(len(reader), start + batch))]
        images = torch.stack([it["image"] for it in items])
        masks = torch.stack([it["mask"][0] for it in items]) > 0.5
        rec, flipped = model(images), model(images.flip(-1))
        dot = (rec.camera.quaternion * flipped.camera.mirror().quaternion).sum(-1).abs().clamp(max=1.0)
        degrees += torch.rad2deg(2 * torch.acos(dot)).tolist()
        kp = torch.stack([it["keypoints"] for it in items])
        has = torch.tensor([bool(it["has_keypoints"]) for it in items])
        sides = mask_box_side(masks.float())
        for v in VARIANTS:
            r = rec if v == "plain" else averaged(rec, flipped, symmetry, v in ("shape", "both"),
                                                  v in ("camera", "both"), max_degrees)  # fmt: skip
            ious[v] += mask_iou(objective.silhouette(r, model.faces), masks).tolist()
            proj, defined = objective.projected_keypoints(model, r)
            kps[v].append((proj, kp[..., :2], (kp[..., 2] > 0.5) & has[:, None] & defined[None], sides))
        held_flags += [str(it["gt_asset"]) in held for it in items]
    held_flags = np.array(held_flags)
    out = {"data": str(data), "split": split, "max_degrees": max_degrees,
           "flip_rotation_degrees": {"median": float(np.median(degrees)), "p90": float(np.percentile(degrees, 90))},
           "variants": {}}  # fmt: skip
    for v in VARIANTS:
        iou = np.array(ious[v])
        proj, target, visible, side = (torch.cat([x[i] for x in kps[v]]).numpy() for i in range(4))
        groups = {}
        for name, g in (("seen", ~held_flags), ("held_out", held_flags)):
            frac, counts = pck_per_keypoint(proj[g], target[g], visible[g], side[g], 0.1)
            groups[name] = {"images": int(g.sum()), "iou": float(iou[g].mean()), "pck": float(mean_pck(frac, counts))}
        out["variants"][v] = groups
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("model")
    p.add_argument("collection")
    p.add_argument("--split", default="test")
    p.add_argument("--renderer", default="drjit")
    p.add_argument("--max-degrees", type=float, default=60.0, help="rotations further apart keep the first camera")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    result = run(load_model(args.model).eval(), args.collection, args.split, args.renderer, args.max_degrees)
    r = result["flip_rotation_degrees"]
    print(f"angle between the image's and the mirrored flip's rotation: median {r['median']:.1f}, p90 {r['p90']:.1f} deg")
    for v, g in result["variants"].items():
        print(f"{v:7s} seen IoU {g['seen']['iou']:.3f} PCK {g['seen']['pck']:.3f} | held out IoU "
              f"{g['held_out']['iou']:.3f} PCK {g['held_out']['pck']:.3f} ({g['seen']['images']} / "
              f"{g['held_out']['images']} images)")  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({**result, "model": args.model}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
