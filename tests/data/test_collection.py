"""Rendered collections: masks = z-buffer coverage of the GT mesh, keypoints, cameras, splits,
resume, determinism, the dataset reader, and Mitsuba's alpha against the z-buffer."""

import json
import re

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from vmr.data.collection import CollectionConfig, intrinsics, orbit_camera, write_collection
from vmr.data.dataset import RenderedCollection
from vmr.data.render_fast import surface_colors, zbuffer_view
from vmr.data.types import AnimatedMesh


def toy_bird(name="toy") -> AnimatedMesh:
    """A body (box), a head (sphere, +z) and two flapping wings (thin boxes) with face colours."""
    body = trimesh.creation.box(extents=(0.6, 0.5, 1.2))
    head = trimesh.creation.icosphere(2, radius=0.3).apply_translation([0, 0.3, 0.8])
    wing = trimesh.creation.box(extents=(1.2, 0.05, 0.5))
    parts = [body, head, wing.copy().apply_translation([0.9, 0.1, 0]), wing.copy().apply_translation([-0.9, 0.1, 0])]
    m = trimesh.util.concatenate(parts)
    v0 = np.asarray(m.vertices, np.float32)
    f = np.asarray(m.faces, np.int64)
    nb, nh, nw = len(body.vertices), len(head.vertices), len(wing.vertices)
    wing_ids = np.arange(nb + nh, len(v0))
    rng = np.random.default_rng(0)
    fc = np.clip(np.asarray([0.8, 0.5, 0.3]) + rng.normal(0, 0.05, (len(f), 3)), 0, 1).astype(np.float32)

    def frame_fn(t):
        v = v0.copy()
        ang = 0.6 * np.sin(2 * np.pi * t / 8)
        for ids, sgn in ((wing_ids[:nw], 1), (wing_ids[nw:], -1)):
            x, y = v[ids, 0], v[ids, 1]
            c, s = np.cos(sgn * ang), np.sin(sgn * ang)
            v[ids, 0], v[ids, 1] = c * x - s * y, s * x + c * y
        return v

    beak = int(np.argmax(v0[:, 2]))
    tip = int(wing_ids[np.argmax(v0[wing_ids, 0])])
    return AnimatedMesh(name=name, category="bird", vertices=v0, faces=f, num_frames=8, frame_fn=frame_fn,
                        face_colors=fc, topology="toy", meta={"keypoints": {"beak": beak, "left_wing_tip": tip}})


def _collection(tmp_path, n=6, **kw):
    cfg = CollectionConfig(assets=["toy", "toy2"], n=n, size=64, seed=3, background="solid", renderer="fast",
                           **kw)
    meshes = {"toy": toy_bird("toy"), "toy2": toy_bird("toy2")}
    return cfg, meshes, write_collection(cfg, tmp_path, meshes=meshes, progress=False)


def test_mask_is_zbuffer_coverage_and_keypoints_are_consistent(tmp_path):
    cfg, _, index = _collection(tmp_path)
    assert len(index["samples"]) == 6 and index["rendered_now"] == 6
    seen_visible = 0
    for s in index["samples"]:
        stem = tmp_path / "samples" / s["id"]
        meta = json.loads(open(f"{stem}.json").read())
        cam = meta["camera"]
        with np.load(f"{stem}.mesh.npz") as z:
            verts, faces = z["vertices"], z["faces"]
        mask = np.asarray(Image.open(f"{stem}.mask.png")) > 127
        rgb = np.asarray(Image.open(f"{stem}.rgb.png"))
        assert rgb.shape == (64, 64, 3) and mask.shape == (64, 64)
        _, index_map = zbuffer_view(verts, faces, np.array(cam["K"]), np.array(cam["R"]), np.array(cam["t"]), 64)
        assert np.array_equal(mask, index_map >= 0)
        assert 0.05 < mask.mean() < 0.9  # framed by the crop rule
        # keypoints: visible ones project inside the mask (within the 1-pixel reach of the rule)
        kp = meta["keypoints"]
        dil = np.pad(mask, 1)
        dil = np.max([dil[i : i + 64, j : j + 64] for i in range(3) for j in range(3)], axis=0)
        for (u, v), vis, present in zip(kp["uv"], kp["visible"], kp["present"]):
            if vis:
                assert present and dil[int(round(v)), int(round(u))]
                seen_visible += 1
        # keypoint uv = projection of the keypoint vertex with the stored camera
        names = kp["names"]
        i = names.index("beak")
        vid = index["assets"][s["asset"]]["keypoint_indices"][i]
        X = np.array(cam["R"]) @ verts[vid] + np.array(cam["t"])
        uv = np.array(cam["K"])[:2, :2] @ (X[:2] / X[2]) + np.array(cam["K"])[:2, 2]
        np.testing.assert_allclose(kp["uv"][i], uv, atol=1e-4)
        assert kp["present"][names.index("tail")] == 0
    assert seen_visible > 0


def test_weak_perspective_twin(tmp_path):
    from renderers.cameras import PerspectiveCamera, WeakPerspectiveCamera, project_points

    _, _, index = _collection(tmp_path, n=2)
    stem = tmp_path / "samples" / index["samples"][0]["id"]
    cam = json.loads(open(f"{stem}.json").read())["camera"]
    verts = torch.from_numpy(np.load(f"{stem}.mesh.npz")["vertices"])[None].double()
    wp = cam["weak_perspective"]
    f64 = lambda x: torch.tensor(x, dtype=torch.float64)[None]  # noqa: E731
    persp = PerspectiveCamera(f64(cam["K"]), f64(cam["R"]), f64(cam["t"]), (64, 64))
    weak = WeakPerspectiveCamera(f64([wp["scale"]]), f64(wp["translation"]), f64(wp["quaternion"]))
    a, b = project_points(verts, persp, (64, 64)), project_points(verts, weak, (64, 64))
    err = (a - b).norm(dim=-1)
    assert err.mean() < 2.5 and err.max() < 8  # perspective vs its linearisation at ~6 radii, 30 deg fov


def test_splits_holdout_resume_determinism_dataset(tmp_path):
    cfg, meshes, index = _collection(tmp_path / "a", n=6, hold_out=["toy2"])
    assert all(s["split"] == "test" for s in index["samples"] if s["asset"] == "toy2")
    assert index["assets"]["toy2"]["held_out"] and not index["assets"]["toy"]["held_out"]
    for s in index["samples"]:
        if s["split"] == "train":
            assert s["frame_time"] < 0.8 * 8
    # resume: nothing re-rendered; a different config is refused
    again = write_collection(cfg, tmp_path / "a", meshes=meshes, progress=False)
    assert again["rendered_now"] == 0 and again["samples"] == index["samples"]
    with pytest.raises(ValueError, match="another config"):
        write_collection(CollectionConfig(**{**cfg.to_dict(), "n": 7}), tmp_path / "a", meshes=meshes,
                         progress=False)
    # determinism: same seed, same pixels
    write_collection(cfg, tmp_path / "b", meshes=meshes, progress=False)
    for s in index["samples"][:2]:
        a = np.asarray(Image.open(tmp_path / "a" / "samples" / f"{s['id']}.rgb.png"))
        b = np.asarray(Image.open(tmp_path / "b" / "samples" / f"{s['id']}.rgb.png"))
        assert np.array_equal(a, b)
    ds = RenderedCollection(tmp_path / "a", split="all", load_mesh=True)
    assert len(ds) == 6
    item = ds[0]
    assert item["image"].shape == (3, 64, 64) and item["mask"].shape == (1, 64, 64)
    assert item["keypoints"].shape == (14, 3) and item["gt_wp_quaternion"].shape == (4,)
    assert item["gt_vertices"].shape[1] == 3 and item["gt_faces"].dtype == torch.int64
    assert len(RenderedCollection(tmp_path / "a", split="test")) >= 3


@pytest.mark.parametrize("change, words", [({"n": 0}, "n=0"), ({"size": 7}, "size=7"),
                                           ({"hold_out": ["toy", "horse"]}, "['horse'] names none of the assets")])
def test_settings_that_make_no_images_are_refused_before_writing(tmp_path, change, words):
    cfg = CollectionConfig(**{**CollectionConfig(assets=["toy"], n=2, size=32, renderer="fast").to_dict(), **change})
    with pytest.raises(ValueError, match=re.escape(words)):
        write_collection(cfg, tmp_path / "c", meshes={"toy": toy_bird("toy")}, progress=False)
    assert not (tmp_path / "c").exists()


def test_mitsuba_alpha_matches_zbuffer():
    pytest.importorskip("mitsuba")
    from vmr.data.render_mitsuba import render_mitsuba

    mesh = toy_bird()
    verts = mesh.frame(2.0)
    K = intrinsics(30.0, 64)
    K[0, 2] += 3.0  # off-centre principal point exercises the offset conversion
    K[1, 2] -= 2.0
    R, t = orbit_camera(40.0, 25.0, 4.5, (0.1, 0.0, 0.0), roll_deg=8.0)
    cols = surface_colors({"face_colors": mesh.face_colors}, len(verts), len(mesh.faces))
    bg = np.full((64, 64, 3), 0.5, np.float32)
    out = render_mitsuba(verts, mesh.faces, cols, K, R, t, 64, background=bg, spp=8)
    a, m = out["alpha"] > 0.5, out["mask"]
    assert m.sum() > 200
    assert (a & m).sum() / (a | m).sum() > 0.95
    assert out["rgb"].shape == (64, 64, 3) and np.allclose(out["rgb"][0, 0], 0.5, atol=0.01)


def test_real_asset_sample(tmp_path, need_data):
    """One sample of a real ro.me bird through the registry (skips without the shared data)."""
    need_data("ro_me_animals", "eagle.json")
    need_data("davis2016")
    cfg = CollectionConfig(assets=["ro_me/eagle"], n=1, size=64, seed=0, background="davis",
                           renderer="fast")
    index = write_collection(cfg, tmp_path, progress=False)
    meta = json.loads(open(tmp_path / "samples" / "000000.json").read())
    assert len(meta["keypoints"]["names"]) == 14 and sum(meta["keypoints"]["present"]) > 5
    assert index["assets"]["ro_me/eagle"]["category"] == "bird"
