"""Real-video reader: DAVIS sequences, frame folders / video files, Labelme keypoints, error handling."""

import json

import numpy as np
import pytest
from PIL import Image

from vmr.data.backgrounds import davis_sequences
from vmr.data.crop import ndc_to_crop_pixels
from vmr.data.realvideo import RealVideo


def test_davis_sequences_load(need_data):
    root = need_data("davis2016", "JPEGImages", "480p", "dog")
    names = [f.name for f, _ in davis_sequences(root)]
    assert {"dog", "camel", "horsejump-high"} <= set(names)
    ds = RealVideo.davis("dog", root, size=64)
    assert len(ds) == 60 and ds.skipped == []
    item = ds[5]
    assert item["image"].shape == (3, 64, 64) and item["mask"].shape == (1, 64, 64)
    assert 0.1 < item["mask"].mean() < 0.9
    # no keypoint files: a zero (K, 3) array of the category's K, flagged
    assert item["category"] == "quadruped" and not item["has_keypoints"]
    assert item["keypoints"].shape == (14, 3) and not item["keypoints"].any()
    # the crop maps back onto the full-frame mask
    rec = ds.record(5)
    _, full = ds.full_frame(5)
    back = rec.uncrop_mask(item["mask"][0].numpy() > 0.5)
    assert (back & full).sum() / (back | full).sum() > 0.85


def _write_frames(tmp_path, n=4, hw=(40, 50)):
    fdir, mdir, kdir = tmp_path / "frames", tmp_path / "masks", tmp_path / "kp"
    for d in (fdir, mdir, kdir):
        d.mkdir()
    for i in range(n):
        img = np.zeros((*hw, 3), np.uint8)
        m = np.zeros(hw, np.uint8)
        m[10:25, 10 + i : 30 + i] = 255
        img[m > 0] = (0, 255, 0)
        Image.fromarray(img).save(fdir / f"{i:05d}.png")
        Image.fromarray(m).save(mdir / f"{i:05d}.png")
        shapes = [{"label": "nose", "points": [[12.0 + i, 15.0]], "shape_type": "point"},
                  {"label": "tail", "points": [[28.0 + i, 20.0]], "shape_type": "point", "flags": {"occluded": True}}]
        (kdir / f"{i:05d}.json").write_text(json.dumps({"shapes": shapes}))
    return fdir, mdir, kdir


def test_folder_with_keypoints(tmp_path):
    fdir, mdir, kdir = _write_frames(tmp_path)
    ds = RealVideo(fdir, mdir, keypoints=kdir, size=32)
    assert len(ds) == 4 and ds.keypoint_names == ["nose", "tail"]
    it = ds[2]
    kp = it["keypoints"].numpy()
    assert kp[:, 2].tolist() == [1.0, 0.0]
    assert it["has_keypoints"]
    # keypoints are in the crop's NDC (y up): back to crop pixels, then to the full frame
    np.testing.assert_allclose(ds.record(2).to_frame(ndc_to_crop_pixels(kp[:1, :2], 32)), [[14.0, 15.0]], atol=1e-4)
    assert it["image"][1].max() > 0.9  # green object inside the crop


def test_missing_mask_raises_or_skips(tmp_path):
    fdir, mdir, _ = _write_frames(tmp_path)
    (mdir / "00001.png").unlink()
    with pytest.raises(ValueError, match="no mask"):
        RealVideo(fdir, mdir)
    with pytest.warns(UserWarning, match="skipped 1"):
        ds = RealVideo(fdir, mdir, on_error="skip")
    assert len(ds) == 3 and ds.skipped[0][0] == 1 and ds.frame_indices == [0, 2, 3]


def test_empty_and_mismatched_masks(tmp_path):
    fdir, mdir, _ = _write_frames(tmp_path)
    Image.fromarray(np.zeros((40, 50), np.uint8)).save(mdir / "00000.png")
    with pytest.raises(ValueError, match="empty"):
        RealVideo(fdir, mdir)
    Image.fromarray(np.full((30, 50), 255, np.uint8)).save(mdir / "00000.png")
    with pytest.raises(ValueError, match="is 50x30 but the frame is 50x40"):
        RealVideo(fdir, mdir)
    with pytest.warns(UserWarning):
        assert len(RealVideo(fdir, mdir, on_error="skip")) == 3


def test_video_file_and_count_mismatch(tmp_path):
    import imageio.v2 as imageio

    fdir, mdir, _ = _write_frames(tmp_path, hw=(48, 64))
    frames = [np.asarray(Image.open(p)) for p in sorted(fdir.glob("*.png"))]
    path = tmp_path / "clip.mp4"
    with imageio.get_writer(path, fps=10, codec="libx264", quality=9, macro_block_size=16) as w:
        for f in frames:
            w.append_data(f)
    ds = RealVideo(path, mdir, size=32)
    assert len(ds) == 4 and ds[3]["image"].shape == (3, 32, 32)
    (mdir / "00003.png").unlink()
    with pytest.raises(ValueError, match="4 frames but"):
        RealVideo(path, mdir)
