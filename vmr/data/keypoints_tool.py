"""Pick keypoint vertices once (-> keypoints.json) and draw them (-> docs/keypoints.png).

    python -m vmr.data.keypoints_tool pick      # needs the shared data; rewrites keypoints.json
    python -m vmr.data.keypoints_tool figure    # rewrites docs/keypoints.png from keypoints.json

Picking works on each topology's reference mesh in the project frame, with coordinates
normalised to its bounding box (0..1 per axis; x = 1 is the animal's left, y = 1 the top,
z = 1 the head end). A rule is one of

    ("max", (dx, dy, dz), region)   vertex maximising the direction within region
                                    {axis: (lo, hi)} (axes "x", "y", "z", normalised)
    ("near", (x, y, z))             vertex nearest the normalised point
    ("mirror", name)                vertex nearest the x-mirrored position of keypoint ``name``
    ("mid", name, (x, y, z))        vertex nearest the midpoint of keypoint ``name`` and a point
    ("index", i)                    a fixed vertex, after looking at the picture
    None                            the animal has no such point (-1)

glb/Flamingo and glb/Horse are the ro.me artwork re-exported with split vertices: their
keypoints are the vertices nearest the ro.me keypoints' positions. The procedural bird's and
quadruped's are structural (see ``vmr.data.procedural``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from vmr.data.keypoints import KEYPOINT_NAMES, KEYPOINTS_FILE

# reference asset (and loader kwargs) per topology; Quaternius: the bind pose (clip None)
REFERENCE = {
    "ro_me_bird": ("ro_me/eagle", {}),
    "ro_me_flamingo": ("ro_me/flamingo", {}),
    "ro_me_quadruped": ("ro_me/horse", {}),
    "ro_me_goat": ("ro_me/goat", {}),
    "ro_me_elk": ("ro_me/elk", {}),
    "glb_flamingo": ("glb/Flamingo", {}),
    "glb_horse": ("glb/Horse", {}),
    "quaternius_cow": ("quaternius/Cow", {"clip": None}),
    "quaternius_deer": ("quaternius/Deer", {"clip": None}),
    "quaternius_fox": ("quaternius/Fox", {"clip": None}),
    "quaternius_horse": ("quaternius/Horse", {"clip": None}),
    "quaternius_wolf": ("quaternius/Wolf", {"clip": None}),
    "spot_cow": ("cow", {}),
    "procedural_bird": ("procedural/bird", {}),
    "procedural_quadruped": ("procedural/quadruped", {}),
}
MAPPED = {"glb_flamingo": "ro_me_flamingo", "glb_horse": "ro_me_quadruped"}

C = (0.42, 0.58)  # the central band in x

EYE = {"mask": "dark"}  # ro.me eyes are the darkest faces (hooves on the goat: then its region decides)

BIRD_RULES = {
    "beak": ("max", (0, 0, 1), {}),
    "crown": ("max", (0, 1, 0), {"z": (0.86, 1.0), "x": C}),
    "left_eye": ("max", (1, 0.3, 0), {"z": (0.89, 0.95)}, EYE),
    "right_eye": ("mirror", "left_eye"),
    "neck": ("max", (0, 1, 0), {"z": (0.8, 0.86), "x": C}),
    "back": ("near", (0.5, 0.2, 0.65)),
    "belly": ("max", (0, -1, 0), {"z": (0.55, 0.7), "x": C}),
    "left_wing_tip": ("max", (1, 1, 0), {}),
    "right_wing_tip": ("max", (-1, 1, 0), {}),
    "left_wing_mid": ("mid", "left_wing_tip", (0.55, 0.15, 0.65)),
    "right_wing_mid": ("mirror", "left_wing_mid"),
    "tail": ("max", (0, 0, -1), {"x": C}),
    "left_foot": ("max", (0, -1, 0), {"x": (0.5, 0.7), "z": (0.3, 0.55)}),
    "right_foot": ("mirror", "left_foot"),
}

MEAN = {"mean": True}
QUAD_RULES = {
    "nose": ("max", (0, 0, 1), {"y": (0.5, 1.0)}),
    "left_eye": ("max", (1, 0.3, 0), {"z": (0.86, 0.95), "y": (0.65, 1.0)}, EYE),
    "right_eye": ("mirror", "left_eye"),
    "left_ear": ("max", (0, 1, 0), {"z": (0.8, 1.0), "x": (0.5, 1.0)}),
    "right_ear": ("mirror", "left_ear"),
    "withers": ("max", (0, 1, 0), {"z": (0.58, 0.68), "x": C}),
    "chest": ("near", (0.5, 0.5, 0.8)),
    "belly": ("max", (0, -1, 0), {"z": (0.4, 0.55), "x": C}, MEAN),
    "tail_base": ("near", (0.5, 0.68, 0.2)),
    "tail_tip": ("max", (0, 0, -1), {"y": (0.45, 1.0)}),
    "left_front_foot": ("max", (0, -1, 0), {"x": (0.5, 1.0), "z": (0.5, 1.0)}, MEAN),
    "right_front_foot": ("max", (0, -1, 0), {"x": (0.0, 0.5), "z": (0.5, 1.0)}, MEAN),
    "left_back_foot": ("max", (0, -1, 0), {"x": (0.5, 1.0), "z": (0.0, 0.5)}, MEAN),
    "right_back_foot": ("max", (0, -1, 0), {"x": (0.0, 0.5), "z": (0.0, 0.5)}, MEAN),
}
QEYE = {"mask": "eye"}

#: per-topology rule overrides (after looking at docs/keypoints.png)
OVERRIDES: dict[str, dict] = {
    "ro_me_flamingo": {
        "left_wing_tip": ("max", (1, -1, 0), {}),
        "right_wing_tip": ("max", (-1, -1, 0), {}),
        "left_wing_mid": ("mid", "left_wing_tip", (0.6, 0.95, 0.4)),
        "back": ("near", (0.5, 1.0, 0.45)),
        "belly": ("max", (0, -1, 0), {"z": (0.38, 0.55), "x": C, "y": (0.6, 1.0)}),
        "neck": ("near", (0.5, 0.95, 0.7)),
        "crown": ("max", (0, 1, 0), {"z": (0.86, 0.97), "x": C}),
        "left_eye": ("max", (1, 0.3, 0), {"z": (0.88, 0.95), "y": (0.8, 1.0)}, EYE),
        "tail": ("max", (0, 0, -1), {"x": C, "y": (0.75, 1.0)}),
        "left_foot": ("max", (0, 0, -1), {"x": (0.5, 1.0)}),
    },
    # goat: the darkest faces are hooves and the horns top the head, so eyes by region only
    "ro_me_goat": {
        "left_ear": ("near", (0.75, 0.8, 0.85)),
        "left_eye": ("max", (1, 0.3, 0), {"z": (0.86, 0.93), "y": (0.65, 0.8)}),
    },
    "ro_me_elk": {"left_ear": ("near", (0.72, 0.75, 0.82))},
    # Spot: horns on top, ears sideways below them; big head over the shoulders
    "spot_cow": {
        "left_ear": ("max", (1, 0, 0), {"y": (0.82, 0.92)}),
        "withers": ("max", (0, 1, 0), {"z": (0.5, 0.6), "x": C}),
    },
}
for _q in ("cow", "deer", "fox", "horse", "wolf"):
    OVERRIDES[f"quaternius_{_q}"] = {
        "left_eye": ("max", (1, 0, 0), {"x": (0.5, 1.0)}, QEYE),  # the eye material's outer vertex
        "withers": ("max", (0, 1, 0), {"z": (0.5, 0.58), "x": C}),
    }
OVERRIDES["quaternius_deer"]["left_ear"] = ("max", (1, 0.5, 0), {"z": (0.7, 1.0), "y": (0.8, 1.0)})  # sideways ears
OVERRIDES["quaternius_cow"]["left_ear"] = ("max", (1, -0.3, 0), {"z": (0.8, 1.0), "y": (0.7, 0.87)})  # not the horns
for _q in ("fox", "wolf"):  # long low tails: the base is where the tail leaves the rump
    OVERRIDES[f"quaternius_{_q}"]["tail_base"] = ("max", (0, 1, 0), {"z": (0.3, 0.36), "x": C})


def _rules(topology: str, category: str) -> dict:
    base = dict(BIRD_RULES if category == "bird" else QUAD_RULES)
    base.update(OVERRIDES.get(topology, {}))
    return base


def pick(
    vertices: np.ndarray,
    rules: dict,
    names: list[str],
    masks: dict | None = None,
    mean_vertices: np.ndarray | None = None,
) -> dict[str, int]:
    """Apply the rules (module docstring) to a rest mesh (V, 3); returns name -> vertex index.

    A "max" rule may carry a 4th element of options: {"mask": key of ``masks`` ((V,) bool,
    e.g. "dark" = vertices of the darkest faces, "eye" = vertices of eye materials; ignored when
    the masked region is empty), "mean": True (use ``mean_vertices``, the animation's time
    average, e.g. feet of a galloping pose, whose legs cross the midline at rest)}.
    """
    masks = masks or {}

    def normed(v):
        v = np.asarray(v, dtype=np.float64)
        lo, hi = v.min(0), v.max(0)
        return (v - lo) / np.maximum(hi - lo, 1e-12)

    n = normed(vertices)
    n_mean = normed(mean_vertices) if mean_vertices is not None else n
    out: dict[str, int] = {}
    # rules referring to another keypoint ("mirror", "mid") run after the ones they refer to
    order = sorted(names, key=lambda k: rules.get(k) is not None and rules[k][0] in ("mirror", "mid"))
    for name in order:
        r = rules.get(name)
        if r is None:
            out[name] = -1
            continue
        kind = r[0]
        if kind == "max":
            opt = r[3] if len(r) > 3 else {}
            nn = n_mean if opt.get("mean") else n
            d = np.asarray(r[1], dtype=np.float64)
            m = np.ones(len(nn), dtype=bool)
            for ax, (a, b) in r[2].items():
                k = "xyz".index(ax)
                m &= (nn[:, k] >= a) & (nn[:, k] <= b)
            if not m.any():
                raise ValueError(f"rule for {name!r}: empty region {r[2]}")
            if opt.get("mask") and (m & masks[opt["mask"]]).any():
                m &= masks[opt["mask"]]
            idx = np.flatnonzero(m)
            out[name] = int(idx[np.argmax(nn[idx] @ d)])
        elif kind == "near":
            out[name] = int(np.argmin(np.linalg.norm(n - np.asarray(r[1]), axis=1)))
        elif kind == "mirror":
            p = n[out[r[1]]].copy()
            p[0] = 1.0 - p[0]
            cand = np.arange(len(n))
            src = rules[r[1]]
            if src[0] == "max" and len(src) > 3 and src[3].get("mask") and masks[src[3]["mask"]].any():
                cand = np.flatnonzero(masks[src[3]["mask"]])  # mirror an eye onto the other eye
            out[name] = int(cand[np.argmin(np.linalg.norm(n[cand] - p, axis=1))])
        elif kind == "mid":
            p = 0.5 * (n[out[r[1]]] + np.asarray(r[2]))
            out[name] = int(np.argmin(np.linalg.norm(n - p, axis=1)))
        elif kind == "index":
            out[name] = int(r[1])
        else:
            raise ValueError(f"unknown rule kind {kind!r} for {name!r}")
    return {k: out[k] for k in names}


def _masks(mesh) -> dict[str, np.ndarray]:
    """Vertex masks for the rules: "dark" (darkest face colour), "eye" (glTF eye materials)."""
    v = len(mesh.vertices)
    masks = {"dark": np.zeros(v, dtype=bool), "eye": np.zeros(v, dtype=bool)}
    if mesh.face_colors is not None:
        lum = mesh.face_colors.sum(1)
        dark = lum <= lum.min() + 1e-6
        masks["dark"][np.unique(mesh.faces[dark])] = True
    mats = mesh.meta.get("primitive_materials")
    if mats is not None and "primitive" in mesh.meta:
        eye_prims = [i for i, nm in enumerate(mats) if nm and "eye" in nm.lower() and "white" not in nm.lower()]
        masks["eye"] = np.isin(mesh.meta["primitive"], eye_prims)
    return masks


def pick_all(data_root=None) -> dict:
    """Pick every topology's keypoints; returns the keypoints.json document."""
    from vmr.data.registry import load_asset

    topo_out: dict[str, dict] = {}
    meshes = {}
    for topo, (asset, kw) in REFERENCE.items():
        mesh = load_asset(asset, data_root=data_root, **kw)
        meshes[topo] = mesh
        names = KEYPOINT_NAMES[mesh.category]
        if topo.startswith("procedural"):
            kp = {k: int(mesh.meta["keypoints"].get(k, -1)) for k in names}
        elif topo in MAPPED:
            src = meshes[MAPPED[topo]]
            skp = topo_out[MAPPED[topo]]["keypoints"]
            kp = {}
            for k in names:
                i = skp.get(k, -1)
                kp[k] = -1 if i < 0 else int(np.argmin(np.linalg.norm(mesh.vertices - src.vertices[i], axis=1)))
        else:
            mean = np.mean([mesh.frame(k) for k in range(mesh.num_frames)], axis=0)
            kp = pick(mesh.vertices, _rules(topo, mesh.category), names, _masks(mesh), mean)
        topo_out[topo] = {
            "category": mesh.category,
            "num_vertices": int(len(mesh.vertices)),
            "reference": asset,
            "keypoints": {k: int(kp.get(k, -1)) for k in names},
        }
    return {
        "about": "Semantic keypoints as vertex indices per topology (vmr.data.keypoints). Picked by "
        "`python -m vmr.data.keypoints_tool pick` on the reference asset, checked in docs/keypoints.png. "
        "Left/right are the animal's own sides (+x is its left in the project frame).",
        "names": KEYPOINT_NAMES,
        "topologies": topo_out,
    }


def figure(path: str | Path, data_root=None) -> None:
    """Draw each topology's reference mesh (side and front views) with labelled keypoints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmr.data.keypoints import keypoint_table
    from vmr.data.registry import load_asset

    table = keypoint_table()["topologies"]
    topos = [t for t in REFERENCE if t in table]
    cols = 4  # two topologies per row, side + front view each
    rows = (len(topos) + 1) // 2
    fig, axs = plt.subplots(rows, cols, figsize=(cols * 4.2, rows * 3.6))
    axs = np.atleast_2d(axs)
    for ax in axs.ravel():
        ax.axis("off")
    for ti, topo in enumerate(topos):
        asset, kw = REFERENCE[topo]
        try:
            mesh = load_asset(asset, data_root=data_root, **kw)
        except FileNotFoundError:
            continue
        v, f = mesh.vertices, mesh.faces
        if mesh.face_colors is not None:
            col = mesh.face_colors
        elif mesh.vertex_colors is not None:
            col = mesh.vertex_colors[f].mean(1)
        else:
            col = np.full((len(f), 3), 0.6)
        kp = table[topo]["keypoints"]
        for j, (a, b, view) in enumerate(((2, 1, "side (z right)"), (0, 1, "front (x right)"))):
            ax = axs[ti // 2, 2 * (ti % 2) + j]
            ax.axis("on")
            # painter's order: faces far from the viewer first (side: from -x; front: from +z)
            depth = v[f].mean(1)[:, 0] if j == 0 else v[f].mean(1)[:, 2]
            order = np.argsort(depth)  # side view looks from +x (the animal's left)
            from matplotlib.collections import PolyCollection

            pc = PolyCollection(
                v[f][order][:, :, [a, b]],
                facecolors=np.clip(col[order], 0, 1),
                edgecolors=(0, 0, 0, 0.15),
                linewidths=0.2,
            )
            ax.add_collection(pc)
            for name, i in kp.items():
                if i < 0:
                    continue
                p = v[i]
                left = "left" in name
                ax.plot(
                    p[a],
                    p[b],
                    "o",
                    ms=3.5,
                    mfc="red" if left else ("blue" if "right" in name else "yellow"),
                    mec="k",
                    mew=0.5,
                )
                short = name.replace("left_", "L.").replace("right_", "R.")
                ax.annotate(short, (p[a], p[b]), fontsize=5.5, xytext=(2, 2), textcoords="offset points")
            ax.set_xlim(v[:, a].min() - 0.05 * np.ptp(v[:, a]), v[:, a].max() + 0.1 * np.ptp(v[:, a]))
            ax.set_ylim(v[:, b].min() - 0.05 * np.ptp(v[:, b]), v[:, b].max() + 0.08 * np.ptp(v[:, b]))
            ax.set_aspect("equal")
            ax.tick_params(labelsize=5)
            ax.set_title(f"{topo} ({asset}) {view}", fontsize=7)
    fig.suptitle("Keypoints per topology (red: animal's left, blue: right); vmr/data/keypoints.json", fontsize=10)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    cmd = argv[0] if argv else "figure"
    repo = Path(__file__).resolve().parents[2]
    if cmd == "pick":
        doc = pick_all()
        with open(KEYPOINTS_FILE, "w") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")
        print(f"wrote {KEYPOINTS_FILE}")
    elif cmd == "figure":
        out = argv[1] if len(argv) > 1 else repo / "docs" / "keypoints.png"
        figure(out)
        print(f"wrote {out}")
    else:
        raise SystemExit(f"usage: python -m vmr.data.keypoints_tool [pick|figure [out.png]]; got {cmd!r}")


if __name__ == "__main__":
    main()
