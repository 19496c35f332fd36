"""How much of the bird's wing phase the basis coefficients carry, before and after adaptation.

    python scripts/demo_beta_phase.py DEMO_OUT       # the folder of `vmr demo --out DEMO_OUT`

A diagnostic of the demo's Chamfer regression (``docs/demo_ablation.md``). The wing phase of each
frame is read from the ground-truth mesh (``DEMO_OUT/video/meshes.npz``): the mean height of its 5 %
most lateral points (the wing tips) after centring and scaling to unit RMS radius. For the
untuned ("before") and adapted ("after") coefficients beta of every frame
(``DEMO_OUT/adapt/predictions.json``) it prints the R^2 of a linear fit of that height from beta,
the spread of beta over the frames, the correlation of the predicted meshes' own wing-tip height
(``adapt/meshes_before/`` and ``adapt/meshes/``) with the ground truth's, and per frame the height
and the two coefficients that correlate most with it. Ground truth is read here to explain a score, never fed to a model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh


def wing_height(verts: np.ndarray) -> float:
    """(V, 3) mesh -> mean y of its 5 % most lateral (|x|) points, centred and at unit RMS radius."""
    c = verts - verts.mean(0)
    c = c / np.sqrt((c**2).sum(1).mean())
    lateral = np.abs(c[:, 0])
    return float(c[lateral >= np.percentile(lateral, 95), 1].mean())


def linear_r2(x: np.ndarray, y: np.ndarray) -> float:
    """R^2 of the least-squares fit y ~ x @ w + b; x (N, K), y (N,)."""
    a = np.c_[x, np.ones(len(x))]
    w, *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(1 - ((a @ w - y) ** 2).sum() / ((y - y.mean()) ** 2).sum())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("demo_out")
    p.add_argument("--every", type=int, default=5, help="print every N-th frame")
    a = p.parse_args(argv)
    root = Path(a.demo_out)
    frames = json.loads((root / "adapt" / "predictions.json").read_text())["frames"]
    gt = np.load(root / "video" / "meshes.npz")["vertices"]
    h = np.array([wing_height(gt[int(f["frame_index"])]) for f in frames])
    beta = {w: np.array([f[w]["beta"] for f in frames]) for w in ("before", "after")}
    corr = np.array([np.corrcoef(beta["before"][:, k], h)[0, 1] for k in range(beta["before"].shape[1])])
    up, down = int(np.argmax(corr)), int(np.argmin(corr))
    for w, b in beta.items():
        print(f"{w:>6}: R^2 of wing-tip height from beta {linear_r2(b, h):.3f}; std of beta over frames "
              f"{b.std(0).mean():.3f}; basis {up} (wings up, r = {corr[up]:+.2f}) range "
              f"{b[:, up].min():.2f}-{b[:, up].max():.2f}, basis {down} (wings down, r = {corr[down]:+.2f}) range "
              f"{b[:, down].min():.2f}-{b[:, down].max():.2f}")  # fmt: skip
    for w, folder in (("before", "meshes_before"), ("after", "meshes")):
        pred = np.array([wing_height(trimesh.load(root / "adapt" / folder / f"{f['name']}.obj", force="mesh",
                                                  process=False).vertices) for f in frames])  # fmt: skip
        print(f"{w:>6}: predicted meshes' wing-tip height: correlation with the ground truth's "
              f"{np.corrcoef(pred, h)[0, 1]:.3f}, range {pred.min():+.2f} to {pred.max():+.2f} "
              f"(ground truth {h.min():+.2f} to {h.max():+.2f})")  # fmt: skip
    print(f"frame  height  beta[{up}] before/after  beta[{down}] before/after")
    for i in range(0, len(frames), a.every):
        print(f"{int(frames[i]['frame_index']):>5}  {h[i]:+.2f}   {beta['before'][i, up]:.2f} / {beta['after'][i, up]:.2f}"
              f"          {beta['before'][i, down]:.2f} / {beta['after'][i, down]:.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
