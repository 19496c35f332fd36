"""The segmenter (vmr/segment): training beats the untrained net and an all-foreground mask on val IoU,
masks come back at the frame's size, checkpoints round-trip, bad inputs raise clear errors."""

import numpy as np
import pytest
import torch

from vmr.data import CollectionConfig, write_collection
from vmr.segment import (
    NetSegmenter,
    Segmenter,
    SegNet,
    SegNetConfig,
    evaluate_segmenter,
    load_segmenter,
    masks_from_segmenter,
    train_segmenter,
    write_segmenter_masks,
)
from vmr.segment.train import mean_iou

STEPS = 40


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    root = tmp_path_factory.mktemp("segcol") / "col"
    cfg = CollectionConfig(assets=["procedural/bird"], n=12, size=32, renderer="fast", background="solid",
                           split_fractions=(0.6, 0.4, 0.0))  # fmt: skip
    write_collection(cfg, root)
    return root


@pytest.fixture(scope="module")
def trained(collection, tmp_path_factory):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = tmp_path_factory.mktemp("segout") / "seg.pt"
        summary = train_segmenter([collection], out, steps=STEPS, batch=8, lr=3e-3, seed=0, size=32, save_every=25,
                                  progress=False)  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    return out, summary


def test_training_beats_untrained_and_all_foreground(collection, trained):
    out, summary = trained
    assert summary["val_images"] > 0 and summary["train_images"] > 0
    torch.manual_seed(0)
    untrained = evaluate_segmenter(NetSegmenter(SegNet(), size=32), collection)
    everything = evaluate_segmenter(lambda im: np.ones(im.shape[:2], bool), collection)
    assert summary["val_iou"] > untrained + 0.2
    assert summary["val_iou"] > everything + 0.2
    # the reported number is the loaded segmenter's number on the same split
    assert evaluate_segmenter(load_segmenter(out), collection) == pytest.approx(summary["val_iou"])


def test_masks_have_the_frame_size_and_reload_identically(trained):
    out, _ = trained
    seg = load_segmenter(out)
    assert isinstance(seg, Segmenter)
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for h, w in [(37, 90), (120, 64), (16, 16), (5, 3)]]
    masks = masks_from_segmenter(frames, seg)
    assert [m.shape for m in masks] == [f.shape[:2] for f in frames]
    assert all(m.dtype == bool for m in masks)
    again = masks_from_segmenter(frames, load_segmenter(out))
    assert all(np.array_equal(a, b) for a, b in zip(masks, again, strict=True))
    assert load_segmenter(out, size=64).size == 64
    ckpt = torch.load(out, weights_only=True)
    assert ckpt["step"] == STEPS and ckpt["size"] == 32


def test_training_is_deterministic(collection, tmp_path):
    torch.set_num_threads(1)
    runs = [train_segmenter(collection, tmp_path / f"s{i}.pt", steps=3, batch=4, size=32, seed=5, progress=False)
            for i in range(2)]  # fmt: skip
    a, b = (torch.load(tmp_path / f"s{i}.pt", weights_only=True)["state_dict"] for i in range(2))
    assert runs[0]["final_loss"] == runs[1]["final_loss"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_write_segmenter_masks_names_masks_like_frames(tmp_path):
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    for name in ("a", "b"):
        cv2.imwrite(str(frames / f"{name}.png"), np.full((20, 30, 3), 200, np.uint8))
    torch.manual_seed(0)
    folder = write_segmenter_masks(frames, NetSegmenter(SegNet(), size=16), tmp_path / "masks")
    assert sorted(p.name for p in folder.iterdir()) == ["a.png", "b.png"]
    assert cv2.imread(str(folder / "a.png"), cv2.IMREAD_UNCHANGED).shape == (20, 30)


def test_mean_iou():
    p = np.array([[[1, 1, 0, 0]], [[0, 0, 0, 0]]], bool)
    t = np.array([[[1, 0, 0, 0]], [[0, 0, 0, 0]]], bool)
    assert mean_iou(p, t) == pytest.approx((0.5 + 1.0) / 2)


def test_bad_inputs(collection, tmp_path):
    seg = NetSegmenter(SegNet(), size=16)
    with pytest.raises(TypeError, match="uint8"):
        seg(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        seg(np.zeros((8, 8), np.uint8))
    with pytest.raises(TypeError, match="numpy array"):
        seg([[0]])
    with pytest.raises(ValueError, match="frame 1"):
        masks_from_segmenter([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 4), np.uint8)], seg)
    with pytest.raises(ValueError, match="shape"):
        masks_from_segmenter([np.zeros((8, 8, 3), np.uint8)], lambda im: np.zeros((4, 4), bool))
    with pytest.raises(TypeError, match="callable"):
        masks_from_segmenter([], "seg.pt")
    with pytest.raises(ValueError, match="multiples of 16"):
        SegNet()(torch.zeros(1, 3, 20, 32))
    with pytest.raises(ValueError, match="groups"):
        SegNetConfig(width=6, groups=4)
    with pytest.raises(ValueError, match="size"):
        NetSegmenter(SegNet(), size=8)
    with pytest.raises(ValueError, match="size=40"):
        train_segmenter(collection, tmp_path / "x.pt", steps=1, size=40, progress=False)
    with pytest.raises(ValueError, match="steps"):
        train_segmenter(collection, tmp_path / "x.pt", steps=0, progress=False)
    with pytest.raises(ValueError, match="lr"):
        train_segmenter(collection, tmp_path / "x.pt", steps=1, lr=-1.0, progress=False)
    with pytest.raises(ValueError, match="device"):
        train_segmenter(collection, tmp_path / "x.pt", steps=1, device="tpu9", progress=False)
    with pytest.raises(FileNotFoundError, match="index.json"):
        train_segmenter(tmp_path, tmp_path / "x.pt", steps=1, progress=False)
    with pytest.raises(ValueError, match="at least one"):
        train_segmenter([], tmp_path / "x.pt", steps=1, progress=False)
    with pytest.raises(FileNotFoundError):
        load_segmenter(tmp_path / "missing.pt")
    torch.save({"kind": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a segmenter checkpoint"):
        load_segmenter(tmp_path / "other.pt")
    assert not (tmp_path / "x.pt").exists()


def test_cli(collection, tmp_path, capsys):
    import argparse

    from vmr.segment import add_train_segmenter_command

    parser = argparse.ArgumentParser()
    add_train_segmenter_command(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["train-segmenter", "--data", f"{collection},", "--out", str(tmp_path / "c.pt"),
                              "--steps", "2", "--batch", "2", "--size", "32", "--quiet"])  # fmt: skip
    assert args.func(args) == 0 and (tmp_path / "c.pt").is_file()
    assert "val IoU" in capsys.readouterr().out
    args = parser.parse_args(["train-segmenter", "--data", ",", "--out", str(tmp_path / "d.pt")])
    with pytest.raises(ValueError, match="--data"):
        args.func(args)


def test_checkpoint_every_n_steps_and_at_the_end(collection, tmp_path, monkeypatch):
    import vmr.checkpoint

    saved = []
    real = vmr.checkpoint.atomic_torch_save
    monkeypatch.setattr(vmr.checkpoint, "atomic_torch_save", lambda obj, path: saved.append(obj["step"]) or real(obj, path))
    train_segmenter(collection, tmp_path / "p.pt", steps=5, batch=2, size=32, save_every=2, progress=False)
    assert saved == [2, 4, 5]
    assert torch.load(tmp_path / "p.pt", weights_only=True)["val_iou"] is not None


def test_adapt_without_masks_uses_the_segmenter(collection, trained, tmp_path):
    """`vmr adapt --segmenter FILE` on a frame folder without masks: the segmenter writes one mask per
    frame, named like the frames, and no ground-truth masks are claimed for scoring."""
    import shutil

    from vmr.adapt.cli import open_video

    frames = tmp_path / "frames"
    frames.mkdir()
    for i, src in enumerate(sorted((collection / "samples").glob("*.rgb.png"))[:3]):
        shutil.copy(src, frames / f"{i:05d}.png")
    with pytest.raises(ValueError, match="--segmenter"):
        open_video(frames, None, 32)
    items, names, gt = open_video(frames, None, 32, segmenter=trained[0], mask_dir=tmp_path / "masks")
    assert names == ["00000", "00001", "00002"] and gt is None and len(items) == 3
    assert sorted(p.name for p in (tmp_path / "masks").glob("*.png")) == ["00000.png", "00001.png", "00002.png"]
