"""``vmr adapt`` end to end on every available backend (64 px tiny model, 2 frames, 2 iterations): every output
is written and agrees with the others (masks re-rendered from the JSON cameras and OBJ meshes, J from the mask
PNGs, the GLB's morph targets against the OBJs); one-line errors."""

import json

import imageio.v2 as imageio
import numpy as np
import pygltflib
import pytest
import torch
import trimesh
from PIL import Image

import renderers
from tests.adapt.synthetic import H, W, write_video
from tests.model.tiny import TINY_IMAGE_SIZE, run_vmr, write_tiny_model
from vmr.adapt.cli import add_adapt_command
from vmr.data.crop import CropRecord
from vmr.eval.iou import silhouette_masks
from vmr.io.mesh import read_mesh

NAMES = ["frame_a", "frame_b"]
FPS = 10.0


@pytest.fixture(scope="module", params=["torch", "warp", "drjit"])
def run(request, tmp_path_factory):
    backend = request.param
    status = renderers.available().get(backend)
    if status != "available":
        pytest.skip(f"{backend}: {status}")
    root = tmp_path_factory.mktemp(f"adapt_{backend}")
    frames, masks, _ = write_video(root, 2, NAMES)
    model = write_tiny_model(root / "tiny.pt")
    out = root / "out"
    argv = ["adapt", "--checkpoint", model, "--video", frames, "--masks", masks, "--out", out, "--renderer", backend,
            "--window", 2, "--stride", 1, "--iterations", 2, "--batch-size", 2, "--display-size", 64, "--fps", FPS,
            "--quiet"]
    with pytest.MonkeyPatch.context() as mp:
        rc = run_vmr(argv, add_adapt_command, mp)
    return {"backend": backend, "rc": rc, "out": out, "masks": masks, "frames": frames, "root": root,
            "model": model, "argv": argv}


def test_every_output_is_written(run):
    out = run["out"]
    assert run["rc"] == 0
    for name in NAMES:
        for folder in ("meshes", "meshes_before"):
            for ext in ("obj", "mtl", "png"):
                assert (out / folder / f"{name}.{ext}").is_file()
        for folder in ("masks_before", "masks_after"):
            m = np.asarray(Image.open(out / folder / f"{name}.png"))
            assert m.shape == (H, W) and set(np.unique(m)) <= {0, 255}  # full frame size, binary
    for f in ("predictions.json", "metrics.json", "video.mp4", "contact.png", "animation.glb", "adapt.ckpt.pt"):
        assert (out / f).is_file(), f


def test_masks_are_the_json_cameras_rendering_the_obj_meshes(run):
    out = run["out"]
    pred = json.loads((out / "predictions.json").read_text())
    assert [f["name"] for f in pred["frames"]] == NAMES
    for stage, meshes in (("after", "meshes"), ("before", "meshes_before")):
        for f in pred["frames"]:
            mesh = read_mesh(out / meshes / f"{f['name']}.obj")
            verts = torch.as_tensor(mesh.verts, dtype=torch.float32)[None]
            cam = renderers.WeakPerspectiveCamera.from_vector(torch.tensor([f[stage]["camera"]["vector"]]),
                                                              z_offset=pred["z_offset"])
            sil = silhouette_masks(verts, torch.as_tensor(mesh.faces).long(), cam, TINY_IMAGE_SIZE, run["backend"])[0]
            full = CropRecord.from_dict(f["crop"]).uncrop_mask(sil.numpy())
            png = np.asarray(Image.open(out / f"masks_{stage}" / f"{f['name']}.png")) > 127
            assert np.mean(full != png) < 0.002, (stage, f["name"])  # OBJ coordinates are rounded to 1e-6
            assert len(f[stage]["beta"]) >= 1 and abs(sum(f[stage]["beta"]) - 1) < 1e-5


def test_metrics_score_the_written_masks(run):
    out = run["out"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["renderer"] == run["backend"]
    assert m["mask_iou"]["frames"] == {"withheld": 0, "trained_on": 2}  # frames 0 and 1: none is 2 mod 5
    assert m["mask_iou"]["after"]["interpolation"] is None
    video = m["video"]
    assert video["protocol_frame"] == "full frame"
    for stage in ("before", "after"):
        j = []
        for name in NAMES:
            pred = np.asarray(Image.open(out / f"masks_{stage}" / f"{name}.png")) > 127
            gt = np.asarray(Image.open(run["masks"] / f"{name}.png")) > 127
            j.append((pred & gt).sum() / max((pred | gt).sum(), 1))
        assert np.allclose(video[stage]["per_frame"]["J"], j)
        assert set(video[stage]["consistency"]) >= {"translation_px", "rotation_deg", "second_difference"}
    assert video["before"]["protocol"] == "untrained" and video["after"]["protocol"] == "oracle"
    assert [w["iterations"] for w in m["windows"]] == [2]


def test_video_has_before_and_after_rows_of_three_panels(run):
    frames = imageio.mimread(run["out"] / "video.mp4")
    assert len(frames) == 2
    assert frames[0].shape == (2 * 64, 3 * 64, 3)


def test_glb_animation_loads_back_with_every_frame(run):
    out = run["out"]
    gltf = pygltflib.GLTF2().load(str(out / "animation.glb"))
    blob = gltf.binary_blob()

    def read(index, width):
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        dtype = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_INT: np.uint32}[acc.componentType]
        data = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset + (acc.byteOffset or 0))
        return data.reshape(acc.count, width) if width > 1 else data

    prim = gltf.meshes[0].primitives[0]
    base = read(prim.attributes.POSITION, 3)
    assert len(prim.targets) == len(NAMES)
    for k, name in enumerate(NAMES):  # frame k: base + target k is the adapted mesh of frame k
        frame = base + read(prim.targets[k]["POSITION"], 3)
        obj = read_mesh(out / "meshes" / f"{name}.obj").verts
        d = np.linalg.norm(frame[:, None] - obj[None], axis=-1)
        assert d.min(1).max() < 1e-5 and d.min(0).max() < 1e-5  # same points (glTF splits seam vertices)
    sampler = gltf.animations[0].samplers[0]
    assert sampler.interpolation == "STEP"
    assert np.allclose(read(sampler.input, 1), np.arange(len(NAMES)) / FPS)
    assert np.array_equal(read(sampler.output, 1).reshape(len(NAMES), len(NAMES)), np.eye(len(NAMES)))
    assert gltf.animations[0].channels[0].target.path == "weights"
    faces = read(prim.indices, 1).reshape(-1, 3)
    assert faces.max() < len(base)
    scene = trimesh.load(out / "animation.glb")  # another glTF reader takes it too
    assert sum(len(g.faces) for g in scene.geometry.values()) == len(faces)


def test_user_errors_are_one_line(run, tmp_path, capsys, monkeypatch):
    if run["backend"] != "torch":
        pytest.skip("checked once")
    base = ["adapt", "--checkpoint", run["model"], "--out", tmp_path / "o", "--renderer", "torch", "--quiet"]
    cases = [
        (["--video", run["frames"]], "--masks"),
        (["--video", tmp_path / "nothing", "--masks", run["masks"]], "no such file or folder"),
        (["--video", run["frames"], "--masks", tmp_path / "none"], "--masks"),
        (["--video", run["frames"], "--masks", run["masks"], *[f"--no-{n}" for n in
          ("mask", "texture", "laplacian", "arap", "texture-invariance", "part", "base-invariance")]], "switched off"),
    ]
    for extra, text in cases:
        assert run_vmr([*base, *extra], add_adapt_command, monkeypatch) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and text in err and err.startswith("vmr adapt: error:"), err
    again = [a if a != run["out"] else a for a in run["argv"]]
    assert run_vmr(again, add_adapt_command, monkeypatch) == 2
    err = capsys.readouterr().err.strip()
    assert "--resume" in err and "\n" not in err


def test_davis_layout_finds_its_annotations_and_names_masks_like_the_frames(tmp_path):
    from vmr.adapt.cli import open_video

    frames, masks, names = write_video(tmp_path / "tmp", 2, ["00000", "00001"])
    seq_frames = tmp_path / "DAVIS" / "JPEGImages" / "480p" / "seq"
    seq_masks = tmp_path / "DAVIS" / "Annotations" / "480p" / "seq"
    seq_frames.mkdir(parents=True)
    seq_masks.mkdir(parents=True)
    for n in names:
        Image.open(frames / f"{n}.png").convert("RGB").save(seq_frames / f"{n}.jpg", quality=95)
        (seq_masks / f"{n}.png").write_bytes((masks / f"{n}.png").read_bytes())
    items, got_names, gt = open_video(seq_frames, None, TINY_IMAGE_SIZE)
    assert got_names == names and len(items) == 2
    assert [m.shape for m in gt] == [(H, W)] * 2
    assert items[0]["image"].shape == (3, TINY_IMAGE_SIZE, TINY_IMAGE_SIZE)


def test_frames_without_masks_stop_the_run_or_are_skipped_with_the_flag(tmp_path):
    from vmr.adapt.cli import open_video

    frames, masks, names = write_video(tmp_path, 3, ["00000", "00001", "00002"])
    (masks / "00001.png").unlink()
    with pytest.raises(ValueError, match="has no mask.*--skip-frames-without-mask"):
        open_video(frames, masks, TINY_IMAGE_SIZE)
    with pytest.warns(UserWarning, match="skipped 1"):
        items, got_names, gt = open_video(frames, masks, TINY_IMAGE_SIZE, skip_unmasked=True)
    assert got_names == ["00000", "00002"] and len(items) == len(gt) == 2
