"""The procedural quadruped (``vmr.data.procedural.procedural_quadruped``): one topology for every
seed, watertight outward parts, the project frame, a looping walk, real variety of legs, and the
``procedural/quadruped@N`` assets / ``procedural_quadrupeds`` group in collections."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vmr.data import registry as reg
from vmr.data.assets import signed_volume
from vmr.data.collection import CollectionConfig, expand_assets, is_held_out, write_collection
from vmr.data.dataset import RenderedCollection
from vmr.data.keypoints import KEYPOINT_NAMES, flip_permutation, keypoint_table, keypoints_for
from vmr.data.procedural import procedural_bird, procedural_quadruped

PARTS = ["body", "neck", "head", "snout", "left_eye", "right_eye", "left_ear", "right_ear", "tail"] + [
    f"{leg}_{seg}" for leg in ("left_front", "right_front", "left_back", "right_back") for seg in ("upper", "lower", "hoof")
]


def _kp(mesh, verts=None):
    names, idx = keypoints_for(mesh)
    v = mesh.vertices if verts is None else verts
    return {n: v[i] for n, i in zip(names, idx)}


def _part_faces(mesh, name):
    part = mesh.meta["part"]
    pid = mesh.meta["part_names"].index(name)
    f = mesh.faces[(part[mesh.faces] == pid).all(1)]
    assert (part[mesh.faces] == pid).any(1).sum() == len(f), f"{name}: faces mixing parts"
    return f


def _is_closed_and_consistent(faces) -> bool:
    """Every directed edge once and its reverse once: closed (watertight) with one winding."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = {tuple(x) for x in e.tolist()}
    return len(directed) == len(e) and all((b, a) in directed for a, b in directed)


def test_one_topology_for_every_seed():
    meshes = [procedural_quadruped(seed=s, num_frames=8) for s in (0, 1, 5, 13)]
    table = keypoint_table()["topologies"]["procedural_quadruped"]
    for m in meshes:
        assert m.category == "quadruped" and m.topology == "procedural_quadruped"
        assert m.vertices.shape == meshes[0].vertices.shape == (table["num_vertices"], 3)
        np.testing.assert_array_equal(m.faces, meshes[0].faces)
        np.testing.assert_array_equal(m.meta["part"], meshes[0].meta["part"])
        assert m.meta["part_names"] == PARTS and not m.meta["winding_flipped"]
        names, idx = keypoints_for(m)
        assert names == KEYPOINT_NAMES["quadruped"] and (idx >= 0).all() and len(set(idx.tolist())) == len(idx)
        assert [table["keypoints"][n] for n in names] == idx.tolist() == [m.meta["keypoints"][n] for n in names]
        assert m.vertex_colors.shape == m.vertices.shape and 0 <= m.vertex_colors.min() <= m.vertex_colors.max() <= 1
    assert [m.meta["seed"] for m in meshes] == [0, 1, 5, 13]
    assert meshes[1].meta["params"] != meshes[2].meta["params"]
    assert np.abs(meshes[1].vertex_colors - meshes[2].vertex_colors).max() > 0.1
    np.testing.assert_array_equal(procedural_quadruped(seed=5, num_frames=8).frame(3.5), meshes[2].frame(3.5))
    with pytest.raises(ValueError, match="num_frames"):
        procedural_quadruped(seed=1, num_frames=0)


@pytest.mark.parametrize("seed", [1, 4])
def test_every_part_is_watertight_and_outward(seed):
    m = procedural_quadruped(seed=seed, num_frames=8)
    assert signed_volume(m.vertices, m.faces) > 0
    covered = 0
    for name in PARTS:
        f = _part_faces(m, name)
        covered += len(f)
        assert _is_closed_and_consistent(f), f"{name} is not a closed, consistently wound surface"
        for t in (None, 2.0):  # rest and a walking frame (rigid motions keep the winding)
            v = m.vertices if t is None else m.frame(t)
            assert signed_volume(v, f) > 0, f"{name} (frame {t}) is inside-out"
    assert covered == len(m.faces)


@pytest.mark.parametrize("seed", [1, 2, 3, 5, 8])
def test_frame_conventions(seed):
    m = procedural_quadruped(seed=seed, num_frames=8)
    kp = _kp(m)
    v = m.vertices
    # head toward +z: the nose is the foremost keypoint and (nearly) the foremost vertex
    assert kp["nose"][2] > kp["withers"][2] > kp["tail_base"][2]
    assert kp["nose"][2] == max(p[2] for p in kp.values()) and kp["nose"][2] > v[:, 2].max() - 0.03
    # standing on its feet: the four feet are the lowest keypoints, on y = 0; the lowest vertices are hooves / paws
    feet = [n for n in kp if n.endswith("_foot")]
    assert len(feet) == 4 and max(kp[n][1] for n in feet) < min(p[1] for n, p in kp.items() if n not in feet)
    np.testing.assert_allclose([kp[n][1] for n in feet], 0.0, atol=1e-6)
    low = m.meta["part_names"][m.meta["part"][np.argmin(v[:, 1])]]
    assert low.endswith("_hoof") and v[:, 1].min() > -0.03
    assert kp["withers"][1] > kp["belly"][1] > 0.1 and kp["tail_tip"][1] > 0.05
    # the animal's left is +x; mirror pairs at equal |x| and equal y, z in the rest pose
    names = KEYPOINT_NAMES["quadruped"]
    flip = flip_permutation("quadruped")
    for i, n in enumerate(names):
        mirror = kp[names[flip[i]]]
        if n.startswith("left_"):
            assert kp[n][0] > 0.01 and mirror[0] < -0.01
        elif not n.startswith("right_"):
            assert abs(kp[n][0]) < 1e-6, n
        np.testing.assert_allclose(kp[n] * [-1, 1, 1], mirror, atol=1e-5)
    # ... and so are the left / right parts as point sets (their rings may run the other way round)
    pn, part = m.meta["part_names"], m.meta["part"]
    for name in [n for n in pn if n.startswith("left_")]:
        a, b = v[part == pn.index(name)], v[part == pn.index(name.replace("left_", "right_"))]
        gap = np.linalg.norm(a[:, None] * [-1, 1, 1] - b[None], axis=2).min(1)
        assert gap.max() < 1e-5, name


def test_walk_cycle_loops_and_moves_legs_in_diagonal_pairs():
    nf = 24
    m = procedural_quadruped(seed=3, num_frames=nf)
    np.testing.assert_allclose(m.frame_fn(0.0), m.frame_fn(float(nf)), atol=1e-5)  # the pose itself loops
    np.testing.assert_allclose(m.frame(nf - 1e-3), m.frame(0), atol=1e-3)
    np.testing.assert_array_equal(m.frame(nf), m.frame(0))
    frames = [m.frame(t) for t in range(nf)]
    size = np.ptp(m.vertices, axis=0).max()
    assert min(np.abs(frames[k] - frames[0]).max() for k in range(2, nf - 1)) > 0.02 * size
    names, idx = keypoints_for(m)
    feet = {n: np.array([f[idx[names.index(n)]] for f in frames]) for n in names if n.endswith("_foot")}
    for path in feet.values():
        assert np.ptp(path[:, 2]) > 0.15, "each foot swings forward and back"
        assert path[:, 1].max() > 0.03 and path[:, 1].min() > -0.03, "each foot lifts in its swing, none sinks"
    z = {n: p[:, 2] - p[:, 2].mean() for n, p in feet.items()}
    corr = lambda a, b: float(np.corrcoef(z[a], z[b])[0, 1])  # noqa: E731
    assert corr("left_front_foot", "right_back_foot") > 0.9 and corr("right_front_foot", "left_back_foot") > 0.9
    assert corr("left_front_foot", "right_front_foot") < -0.9
    # the head nods and the tail sways
    for n in ("nose", "tail_tip"):
        track = np.array([f[idx[names.index(n)]] for f in frames])
        assert np.ptp(track, axis=0).max() > 0.01, n


def test_legs_span_short_to_long_over_the_training_seeds():
    ratios, clearance = [], []
    for s in reg.TRAINING_SEEDS:
        m = procedural_quadruped(seed=s, num_frames=4)
        p = m.meta["params"]
        body = m.vertices[m.meta["part"] == m.meta["part_names"].index("body")]
        length = np.ptp(body[:, 2])
        # the legs' joints with the body (shoulders / hips) stand leg_len above the ground (feet at y = 0)
        ratios.append(p["leg_len"] / length)
        clearance.append(body[:, 1].min() / length)
    assert min(ratios) < 0.4 and max(ratios) > 0.85, ratios
    assert np.corrcoef(ratios, clearance)[0, 1] > 0.9  # long legs: the belly really is high
    assert max(clearance) - min(clearance) > 0.4


def test_registry_names_groups_and_hold_out():
    m = reg.load_asset("procedural/quadruped@3")
    assert m.category == "quadruped" and m.topology == "procedural_quadruped"
    assert m.meta["asset"] == "procedural/quadruped@3" and m.meta["seed"] == 3
    np.testing.assert_array_equal(m.vertices, procedural_quadruped(seed=3).vertices)
    assert reg.load_asset("procedural/quadruped").meta["asset"] == "procedural/quadruped"
    assert reg.procedural_name("quadruped", 4) == "procedural/quadruped@4"
    assert "procedural/quadruped" in reg.list_assets(available_only=False)
    quads = expand_assets("procedural_quadrupeds")
    assert quads == [f"procedural/quadruped@{k}" for k in reg.TRAINING_SEEDS] == expand_assets("procedural/quadruped@1..8")
    names = expand_assets("procedural_birds,procedural_quadrupeds")
    assert len(names) == 16
    # the bird and the quadruped of one seed are different identities
    assert [n for n in names if is_held_out(n, ["quadruped@3"])] == ["procedural/quadruped@3"]
    assert [n for n in names if is_held_out(n, ["bird@3"])] == ["procedural/bird@3"]
    assert procedural_bird(seed=3, num_frames=2).category == "bird"


def test_collection_of_the_group_renders_with_keypoints_on_the_animal(tmp_path):
    cfg = CollectionConfig(assets=["procedural_quadrupeds"], n=4, size=64, renderer="fast", background="solid",
                           seed=0, hold_out=["quadruped@2"])  # fmt: skip
    index = write_collection(cfg, tmp_path / "coll", progress=False)
    assert [s["asset"] for s in index["samples"]] == [f"procedural/quadruped@{k}" for k in range(1, 5)]
    assert len(index["assets"]) == 8
    assert {a["category"] for a in index["assets"].values()} == {"quadruped"}
    assert {a["topology"] for a in index["assets"].values()} == {"procedural_quadruped"}
    assert len({tuple(a["keypoint_indices"]) for a in index["assets"].values()}) == 1
    assert [n for n, a in index["assets"].items() if a["held_out"]] == ["procedural/quadruped@2"]
    ds = RenderedCollection(tmp_path / "coll", split="all")
    assert len(ds) == 4 and {ds[i]["category"] for i in range(4)} == {"quadruped"}
    inside = []
    for sample in index["samples"]:
        stem = tmp_path / "coll" / "samples" / sample["id"]
        mask = np.asarray(Image.open(f"{stem}.mask.png")) > 127
        assert mask.mean() > 0.03
        kp = json.loads(Path(f"{stem}.json").read_text())["keypoints"]
        assert kp["names"] == KEYPOINT_NAMES["quadruped"] and all(kp["present"]) and sum(kp["visible"]) >= 5
        # a keypoint (crop pixels, occluded ones too) counts as on the animal within one pixel of the mask
        grown = mask.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                grown |= np.roll(np.roll(mask, dy, 0), dx, 1)
        s = mask.shape[0]
        for u, v in np.round(np.asarray(kp["uv"])).astype(int):
            inside.append(bool(0 <= u < s and 0 <= v < s and grown[v, u]))
    assert np.mean(inside) > 0.8, f"only {np.mean(inside):.2f} of the keypoints project onto the mask"
