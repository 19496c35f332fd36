"""The one dataset item format: every reader's items, collate + DataLoader, ground_truth=False, transform=."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from PIL import Image

from renderers.cameras import PerspectiveCamera
from vmr.data import (
    GT_KEYS,
    GT_PREFIX,
    ITEM_KEYS,
    KEYPOINT_NAMES,
    CollectionConfig,
    DatasetItem,
    RealVideo,
    RenderedCollection,
    RenderedVideo,
    VideoConfig,
    collate,
    ndc_to_crop_pixels,
    write_collection,
    write_video,
)

S = 32


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A small collection and a small video of the built-in procedural bird (no shared data needed)."""
    root = tmp_path_factory.mktemp("rendered")
    view = dict(size=S, background="solid", renderer="fast")
    write_collection(CollectionConfig(assets=["procedural/bird"], n=8, seed=1, **view), root / "coll", progress=False)
    write_video(VideoConfig(asset="procedural/bird", frames=8, seed=2, **view), root / "video", progress=False,
                mp4=False)  # fmt: skip
    return root


def _real_folder(tmp_path, n=6, hw=(40, 50)):
    """Frames + masks + Labelme keypoints for the even frames only (odd frames have none)."""
    fdir, mdir, kdir = tmp_path / "frames", tmp_path / "masks", tmp_path / "kp"
    for d in (fdir, mdir, kdir):
        d.mkdir(parents=True)
    for i in range(n):
        m = np.zeros(hw, np.uint8)
        m[8:30, 5 + i : 35 + i] = 255
        img = np.zeros((*hw, 3), np.uint8)
        img[m > 0] = (0, 200, 0)
        Image.fromarray(img).save(fdir / f"{i:05d}.png")
        Image.fromarray(m).save(mdir / f"{i:05d}.png")
        if i % 2 == 0:
            shapes = [{"label": "beak", "points": [[6.0 + i, 10.0]], "shape_type": "point"}]
            (kdir / f"{i:05d}.json").write_text(json.dumps({"shapes": shapes}))
    return fdir, mdir, kdir


def _readers(rendered, tmp_path, **kw):
    fdir, mdir, kdir = _real_folder(tmp_path)
    return {
        "collection": RenderedCollection(rendered / "coll", split="all", **kw),
        "video": RenderedVideo(rendered / "video", **kw),
        "real": RealVideo(fdir, mdir, keypoints=kdir, size=S, category="bird", **kw),
    }


def _check_item(item: dict, category: str) -> None:
    """The documented shapes, dtypes and ranges of a DatasetItem (types.DatasetItem's docstring)."""
    assert ITEM_KEYS <= set(item) and set(item) - ITEM_KEYS <= GT_KEYS
    assert all(v is not None for v in item.values())
    k = len(KEYPOINT_NAMES[category])
    assert item["image"].shape == (3, S, S) and item["image"].dtype == torch.float32
    assert 0 <= float(item["image"].min()) and float(item["image"].max()) <= 1
    assert item["mask"].shape == (1, S, S) and item["mask"].dtype == torch.float32
    assert set(item["mask"].unique().tolist()) <= {0.0, 1.0} and item["mask"].sum() > 0
    assert item["keypoints"].shape == (k, 3) and item["keypoints"].dtype == torch.float32
    assert set(item["keypoints"][:, 2].unique().tolist()) <= {0.0, 1.0}
    assert item["keypoints"][:, :2].abs().max() < 2  # NDC of the crop, not pixels
    assert isinstance(item["has_keypoints"], bool)
    if not item["has_keypoints"]:
        assert not item["keypoints"].any()
    assert item["crop_box"].shape == (4,) and item["crop_box"].dtype == torch.float32
    x0, y0, x1, y1 = item["crop_box"].tolist()
    assert x1 - x0 == pytest.approx(y1 - y0) and x1 > x0  # a square
    assert item["frame_size"].shape == (2,) and item["frame_size"].dtype == torch.int64
    assert item["category"] == category
    assert isinstance(item["id"], str) and isinstance(item["name"], str) and isinstance(item["frame_index"], int)


def test_keys_are_documented_and_separated():
    doc = DatasetItem.__doc__
    for key in ITEM_KEYS | GT_KEYS:
        assert f"``{key}``" in doc, f"DatasetItem's docstring does not document {key!r}"
    assert all(k.startswith(GT_PREFIX) for k in GT_KEYS) and not any(k.startswith(GT_PREFIX) for k in ITEM_KEYS)


def test_every_reader_returns_the_documented_item(rendered, tmp_path):
    readers = _readers(rendered, tmp_path)
    for kind, ds in readers.items():
        for i in range(len(ds)):
            _check_item(ds[i], "bird")
        assert ds[0]["frame_index"] == (-1 if kind == "collection" else 0)
    real = readers["real"]
    assert [real[i]["has_keypoints"] for i in range(len(real))] == [True, False] * 3


def test_keypoints_are_the_gt_cameras_ndc(rendered):
    """Visible keypoints = the GT camera's NDC projection of the keypoint vertices, inside the mask."""
    ds = RenderedCollection(rendered / "coll", split="all", load_mesh=True)
    kp_index = torch.tensor(next(iter(ds.index["assets"].values()))["keypoint_indices"])
    checked = 0
    for i in range(len(ds)):
        it = ds[i]
        cam = PerspectiveCamera(it["gt_K"][None], it["gt_R"][None], it["gt_t"][None], (S, S))
        ndc = cam.transform(it["gt_vertices"][kp_index.clamp(min=0)][None])[0, :, :2]
        vis = it["keypoints"][:, 2] > 0
        torch.testing.assert_close(it["keypoints"][vis, :2], ndc[vis], atol=1e-4, rtol=0)
        uv = np.rint(ndc_to_crop_pixels(it["keypoints"][vis, :2].numpy(), S)).astype(int)
        mask = np.pad(it["mask"][0].numpy(), 1)  # the visibility rule reaches one pixel around
        assert all(mask[v : v + 3, u : u + 3].any() for u, v in uv)
        checked += int(vis.sum())
    assert checked > 0


def test_dataloader_batches_each_reader(rendered, tmp_path):
    for kind, ds in _readers(rendered, tmp_path).items():
        batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, collate_fn=collate)))
        assert set(batch) == set(ds[0]), kind
        assert batch["image"].shape == (4, 3, S, S) and batch["mask"].shape == (4, 1, S, S)
        assert batch["keypoints"].shape == (4, 14, 3) and batch["has_keypoints"].dtype == torch.bool
        assert batch["crop_box"].shape == (4, 4) and batch["frame_size"].shape == (4, 2)
        assert batch["frame_index"].dtype == torch.int64 and len(batch["id"]) == 4
        torch.testing.assert_close(batch["image"][2], ds[2]["image"])
        if kind != "real":
            assert batch["gt_K"].shape == (4, 3, 3) and batch["gt_wp_z0"].shape == (4,)
            assert len(batch["gt_asset"]) == 4


def test_davis_batches_without_keypoints(need_data):
    root = need_data("davis2016", "JPEGImages", "480p", "dog")
    ds = RealVideo.davis("dog", root, size=S)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, collate_fn=collate)))
    assert set(batch) == ITEM_KEYS and batch["image"].shape == (4, 3, S, S)
    assert batch["keypoints"].shape == (4, len(KEYPOINT_NAMES["quadruped"]), 3) and not batch["keypoints"].any()
    assert not batch["has_keypoints"].any() and batch["category"] == ["quadruped"] * 4
    assert batch["frame_size"].tolist() == [[480, 854]] * 4


def _corrupt_ground_truth(root):
    """Overwrite every ground-truth field on disk (cameras, pose times, assets) and delete the meshes."""
    for p in list(root.glob("samples/*.json")):
        meta = json.loads(p.read_text())
        cam = meta["camera"]
        meta["camera"] = {"crop": cam["crop"], "K": "x", "R": "x", "t": "x", "weak_perspective": "x"}
        meta.update(frame_time="x", asset="x", view="x", light="x")
        p.write_text(json.dumps(meta))
    for p in list(root.glob("samples/*.mesh.npz")) + list(root.glob("meshes.npz")):
        p.unlink()
    ann = root / "annotations.json"
    if ann.exists():
        frames = json.loads(ann.read_text())["frames"]
        for a in frames:
            a["camera"] = {"crop": a["camera"]["crop"], "K": "x"}
            a["frame_time"] = "x"
        ann.write_text(json.dumps({"frames": frames}))


def test_ground_truth_false_reads_nothing_of_it(rendered, tmp_path):
    import shutil

    for sub, make in (("coll", lambda r, **k: RenderedCollection(r, split="all", **k)), ("video", RenderedVideo)):
        root = tmp_path / sub
        shutil.copytree(rendered / sub, root)
        before = [make(root, ground_truth=False)[i] for i in range(4)]
        _corrupt_ground_truth(root)
        with pytest.raises((KeyError, ValueError, TypeError)):  # what the GT reader reads is gone
            make(root)[0]
        ds = make(root, ground_truth=False)
        for i, old in enumerate(before):
            new = ds[i]
            assert set(new) == ITEM_KEYS and not any(k.startswith(GT_PREFIX) for k in new)
            for k in ITEM_KEYS:
                assert torch.equal(new[k], old[k]) if isinstance(old[k], torch.Tensor) else new[k] == old[k], k
        batch = collate([ds[i] for i in range(4)])
        assert set(batch) == ITEM_KEYS
        # the reader's own records keep no ground truth either
        records = json.dumps([getattr(ds, "samples", None), getattr(ds, "frames", None), ds.index])
        assert not re.search(r'"(K|R|t|weak_perspective|frame_time|asset|assets|config|light)"', records)
    with pytest.raises(ValueError, match="ground_truth"):
        RenderedVideo(rendered / "video", ground_truth=False).meshes()
    with pytest.raises(ValueError, match="load_mesh"):
        RenderedCollection(rendered / "coll", load_mesh=True, ground_truth=False)


def test_transform_hook(rendered, tmp_path):
    def mirror(item):
        item = dict(item)
        item["image"] = item["image"].flip(-1)
        kp = item["keypoints"].clone()
        kp[:, 0] = -kp[:, 0]
        item["keypoints"] = kp
        return item

    mirrored = _readers(rendered, tmp_path / "m", transform=mirror)
    for kind, plain in _readers(rendered, tmp_path / "p").items():
        a, b = plain[0], mirrored[kind][0]
        assert torch.equal(b["image"], a["image"].flip(-1)), kind
        assert torch.equal(b["keypoints"][:, 0], -a["keypoints"][:, 0]), kind
    with pytest.raises(TypeError, match="transform"):
        RenderedVideo(rendered / "video", transform="flip")
    fdir, mdir, _ = _real_folder(tmp_path / "x")
    with pytest.raises(TypeError, match="transform"):
        RealVideo(fdir, mdir, transform=3)


def test_collate_errors_and_ragged_meshes(rendered):
    ds = RenderedCollection(rendered / "coll", split="all", load_mesh=True)
    a, b = ds[0], ds[1]
    with pytest.raises(ValueError, match="no items"):
        collate([])
    with pytest.raises(ValueError, match="keys differing"):
        collate([a, {k: v for k, v in b.items() if not k.startswith(GT_PREFIX)}])
    with pytest.raises(ValueError, match="'keypoints' has tensors of different shapes"):
        collate([a, {**b, "keypoints": b["keypoints"][:3]}])
    smaller = {**b, "gt_vertices": b["gt_vertices"][:10]}
    batch = collate([a, smaller])
    assert isinstance(batch["gt_vertices"], list) and batch["gt_vertices"][1].shape == (10, 3)
    assert batch["gt_faces"].shape == (2, *a["gt_faces"].shape)
