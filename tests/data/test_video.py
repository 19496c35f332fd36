"""Ground-truth videos: frame count, consistent shapes, MP4, per-frame meshes, dataset, contact sheet, CLI."""

import argparse
import json

import numpy as np
import trimesh
from PIL import Image

from vmr.data.cli import add_data_commands, contact_sheet
from vmr.data.dataset import RenderedVideo
from vmr.data.render_fast import zbuffer_view
from vmr.data.types import AnimatedMesh
from vmr.data.video import VideoConfig, write_video


def toy_walker() -> AnimatedMesh:
    body = trimesh.creation.box(extents=(0.5, 0.5, 1.4))
    leg = trimesh.creation.box(extents=(0.15, 0.8, 0.15))
    legs = [leg.copy().apply_translation([x, -0.6, z]) for x in (-0.2, 0.2) for z in (-0.5, 0.5)]
    m = trimesh.util.concatenate([body, *legs])
    v0 = np.asarray(m.vertices, np.float32)
    nb = len(body.vertices)

    def frame_fn(t):
        v = v0.copy()
        v[nb:, 2] += 0.2 * np.sin(2 * np.pi * t / 10) * np.sign(v0[nb:, 0])
        return v

    return AnimatedMesh(name="walker", category="quadruped", vertices=v0, faces=np.asarray(m.faces, np.int64),
                        num_frames=10, frame_fn=frame_fn, vertex_colors=np.full((len(v0), 3), 0.6, np.float32),
                        topology="walker", meta={"keypoints": {"nose": int(np.argmax(v0[:, 2]))}})


def test_video_writes_frames_masks_meshes_mp4(tmp_path):
    import imageio.v2 as imageio

    assert VideoConfig().frames >= 100
    cfg = VideoConfig(asset="walker", frames=12, size=64, background="solid", seed=1, renderer="fast")
    index = write_video(cfg, tmp_path, mesh=toy_walker(), progress=False)
    assert index["num_frames"] == 12 and index["eval_frames"] == [0, 10]
    frames = sorted((tmp_path / "frames").glob("*.png"))
    masks = sorted((tmp_path / "masks").glob("*.png"))
    assert len(frames) >= 12 and len(masks) == len(frames)
    assert {np.asarray(Image.open(p)).shape for p in frames} == {(64, 64, 3)}
    assert {np.asarray(Image.open(p)).shape for p in masks} == {(64, 64)}
    with np.load(tmp_path / "meshes.npz") as z:
        assert z["vertices"].shape == (12, len(toy_walker().vertices), 3) and z["faces"].shape[1] == 3
        verts, faces = z["vertices"], z["faces"]
    reader = imageio.get_reader(tmp_path / "video.mp4")
    assert sum(1 for _ in reader) == 12
    reader.close()
    ds = RenderedVideo(tmp_path, load_mesh=True)
    assert len(ds) == 12 and ds.eval_frames == [0, 10]
    item = ds[7]
    assert item["image"].shape == (3, 64, 64) and item["keypoints"].shape == (14, 3)
    # the stored mask is the z-buffer of the stored mesh under the stored camera
    cam = json.loads((tmp_path / "annotations.json").read_text())["frames"][7]["camera"]
    _, idx = zbuffer_view(verts[7], faces, np.array(cam["K"]), np.array(cam["R"]), np.array(cam["t"]), 64)
    assert np.array_equal(item["mask"][0].numpy() > 0.5, idx >= 0)
    # the camera moves smoothly: consecutive azimuths differ by little
    ann = json.loads((tmp_path / "annotations.json").read_text())["frames"]
    az = np.array([a["view"]["azimuth"] for a in ann])
    assert np.abs(np.diff(az)).max() < 20
    sheet = contact_sheet(tmp_path, tmp_path / "sheet.png", max_tiles=6)
    assert Image.open(sheet).size[0] > 0


def test_cli_parses():
    p = argparse.ArgumentParser()
    add_data_commands(p.add_subparsers(dest="command"))
    a = p.parse_args(["data", "collection", "--assets", "ro_me_birds", "--out", "x", "--n", "4", "--size", "64",
                      "--renderer", "mitsuba", "--hold-out", "flamingo,horse"])
    assert a.func.__name__ == "cmd_collection" and a.renderer == "mitsuba" and a.hold_out == "flamingo,horse"
    a = p.parse_args(["data", "video", "--asset", "ro_me/flamingo", "--out", "y"])
    assert a.frames == 100 and a.func.__name__ == "cmd_video"
    a = p.parse_args(["data", "contact-sheet", "d", "--out", "s.png"])
    assert a.func.__name__ == "cmd_contact_sheet"
