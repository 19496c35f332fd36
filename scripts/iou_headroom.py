"""Where a model's mask-IoU gap sits: camera or shape. A diagnostic, never a score.

    python scripts/iou_headroom.py MODEL COLLECTION [--split test] [--steps 300] [--json F]

For every image of the split (seen and held-out groups as ``vmr evaluate``), starting from the
model's prediction, it fits to that image's ground-truth mask (the soft-silhouette mask loss of
training, Adam lr 3e-3):

- "camera": the camera alone (scale, translation, rotation), the predicted shape kept;
- "scale+translation" / "rotation": one part of the camera, the rest as predicted;
- "camera+vertices": the camera and a free offset per vertex (with an edge-length penalty).

and reports the hard IoU (silhouette > 0.5) of each fit. The masks scored are the fits' targets,
so these numbers are ceilings of what a better camera or shape could give, not results: the
difference between "predicted" and "camera" is the part of the gap that lies in the predicted
cameras.
"""

from __future__ import annotations

import argparse
import json

import torch
import torch.nn.functional as F

from renderers.cameras import WeakPerspectiveCamera
from vmr.data import RenderedCollection
from vmr.eval.iou import mask_iou
from vmr.model.evaluate import held_out_assets
from vmr.model.io import load_model
from vmr.model.losses import mask_loss
from vmr.model.objective import Objective, ObjectiveConfig

FITS = ("scale+translation", "rotation", "camera", "camera+vertices")
EDGE_WEIGHT = 10.0  # penalty on squared edge differences of the vertex offsets


def fit(objective: Objective, rec, faces: torch.Tensor, masks: torch.Tensor, kind: str, steps: int) -> torch.Tensor:
    """(B,) hard IoU after ``steps`` Adam steps fitting ``kind`` (one of FITS) of B predictions to masks (B, S, S) bool."""
    cam0 = rec.prediction.cam.detach()
    cam = cam0.clone().requires_grad_(True)
    offsets = torch.zeros_like(rec.verts).requires_grad_(kind == "camera+vertices")
    edges = objective.topology.edges  # (E, 2) unique undirected edges of the model's mesh

    def silhouette() -> torch.Tensor:
        st = cam0[:, :3] if kind == "rotation" else cam[:, :3]
        q = cam0[:, 3:] if kind == "scale+translation" else cam[:, 3:]
        camera = WeakPerspectiveCamera.from_vector(torch.cat([st, F.normalize(q, dim=1)], 1), z_offset=rec.camera.z_offset)
        return objective.renderer.silhouette(rec.verts.detach() + offsets, faces, camera)

    opt = torch.optim.Adam([cam, offsets] if offsets.requires_grad else [cam], lr=3e-3)
    for _ in range(steps):
        loss = mask_loss(silhouette(), masks.float())
        if offsets.requires_grad:
            loss = loss + EDGE_WEIGHT * ((offsets[:, edges[:, 0]] - offsets[:, edges[:, 1]]) ** 2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return mask_iou(silhouette(), masks)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("model")
    p.add_argument("collection")
    p.add_argument("--split", default="test")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--renderer", default="auto")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    model = load_model(a.model).eval()
    for q in model.parameters():
        q.requires_grad_(False)
    reader = RenderedCollection(a.collection, split=a.split, load_mesh=False)
    held = held_out_assets(reader)
    items = [reader[i] for i in range(len(reader))]
    objective = Objective(ObjectiveConfig(renderer=a.renderer), model, int(items[0]["image"].shape[-1]))
    scores: dict[str, list[float]] = {k: [] for k in ("predicted",) + FITS}
    for start in range(0, len(items), a.batch):
        chunk = items[start : start + a.batch]
        images = torch.stack([it["image"] for it in chunk])
        masks = torch.stack([it["mask"][0] for it in chunk]) > 0.5
        with torch.no_grad():
            rec = model(images)
            scores["predicted"] += mask_iou(objective.silhouette(rec, model.faces), masks).tolist()
        for kind in FITS:
            scores[kind] += fit(objective, rec, model.faces, masks, kind, a.steps).tolist()
    groups = {"seen": [it["gt_asset"] not in held for it in items], "held_out": [it["gt_asset"] in held for it in items]}
    table = {g: {"images": sum(sel), **{k: sum(v for v, s in zip(vals, sel) if s) / max(sum(sel), 1)
                                        for k, vals in scores.items()}} for g, sel in groups.items()}  # fmt: skip
    print(f"{'group':<10}{'images':>7}" + "".join(f"{k:>19}" for k in scores))
    for g, row in table.items():
        print(f"{g:<10}{row['images']:>7}" + "".join(f"{row[k]:>19.3f}" for k in scores))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"model": a.model, "collection": a.collection, "split": a.split, "steps": a.steps,
                       "groups": table, "held_out_assets": sorted(held)}, f, indent=1)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
