"""vmr predict: crops by the one rule, UV texture, overlay paste-back, files written (OBJ, GLB, PNGs, JSON), errors."""

import argparse
import json

import cv2
import numpy as np
import pytest
import torch
import trimesh

from renderers.cameras import WeakPerspectiveCamera
from tests.model.tiny import TINY_IMAGE_SIZE, run_vmr, write_tiny_model
from vmr.data.crop import CropRecord, ndc_to_crop_pixels, record_for_bbox, record_for_mask
from vmr.model.predict import (
    InputImage,
    PredictConfig,
    Predictor,
    add_predict_command,
    crop_for,
    load_predictor_model,
    overlay_view,
    paste_render,
    read_inputs,
    resolve_model_path,
    side_camera,
    unique_stems,
    uv_texture,
)
from vmr.model.uv import export_uvs, uv_pixel_centres

H, W = 90, 140  # a non-square input
CENTRE, RADIUS = (80, 40), 25


def _scene(folder, name="bird"):
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (160, 90, 40)
    cv2.circle(img, CENTRE, RADIUS, (30, 200, 250), -1)
    mask = np.zeros((H, W), np.uint8)
    cv2.circle(mask, CENTRE, RADIUS, 255, -1)
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{name}.png"), img)
    cv2.imwrite(str(folder / f"{name}_mask.png"), mask)
    return folder / f"{name}.png", folder / f"{name}_mask.png"


def _run(argv):
    parser = argparse.ArgumentParser(prog="vmr")
    add_predict_command(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["predict", *map(str, argv)])
    return args.func(args)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    image, mask = _scene(root / "a")
    image2, mask2 = _scene(root / "b")  # same stem "bird": written as bird_1
    model = write_tiny_model(root / "tiny.pt")
    out = root / "out"
    rc = _run(["--checkpoint", model, image, image2, "--mask", mask, mask2, "--out", out, "--renderer", "torch"])
    return {"root": root, "image": image, "mask": mask, "model": model, "out": out, "rc": rc}


@pytest.fixture(scope="module")
def predictor(files):
    return Predictor(load_predictor_model(files["model"]), PredictConfig(renderer="torch", side_size=64))


def test_files_written_for_every_image(files):
    assert files["rc"] == 0
    for stem in ("bird", "bird_1"):
        for suffix in (".mesh.obj", ".mesh.mtl", ".mesh.png", ".mesh.glb", ".overlay.png", ".side.png", ".json"):
            path = files["out"] / f"{stem}{suffix}"
            assert path.is_file() and path.stat().st_size > 0, path
    overlay = cv2.imread(str(files["out"] / "bird.overlay.png"))
    assert overlay.shape == (H, W, 3)  # the input's full size
    assert cv2.imread(str(files["out"] / "bird.mesh.png")).shape == (*PredictConfig().texture_size, 3)


def test_glb_loads_back_with_uvs_and_texture(files, predictor):
    mesh = trimesh.load(files["out"] / "bird.mesh.glb", force="mesh", process=False)
    assert isinstance(mesh.visual, trimesh.visual.TextureVisuals)
    image = mesh.visual.material.baseColorTexture
    assert image is not None and image.size == PredictConfig().texture_size[::-1]
    model = predictor.model
    uvs = export_uvs(model.template_vertices, model.faces)
    assert mesh.faces.shape == tuple(model.faces.shape)
    # per face corner, the texture coordinate read back equals the exported OBJ-convention vt
    np.testing.assert_allclose(mesh.visual.uv[mesh.faces], uvs.vt.numpy()[uvs.face_vt.numpy()], atol=1e-6)
    obj = trimesh.load(files["out"] / "bird.mesh.obj", force="mesh", process=False)
    assert obj.visual.uv is not None and obj.visual.material.image is not None


def test_json_has_camera_coefficients_crop(files):
    rec = json.loads((files["out"] / "bird.json").read_text())
    cam = rec["camera"]
    assert cam["scale"] > 0 and len(cam["translation"]) == 2 and len(cam["quaternion"]) == 4
    assert np.linalg.norm(cam["quaternion"]) == pytest.approx(1.0, abs=1e-4)
    assert cam["vector"] == [cam["scale"], *cam["translation"], *cam["quaternion"]]
    assert sum(rec["beta"]) == pytest.approx(1.0, abs=1e-5)
    assert rec["crop"]["source"] == "mask" and rec["frame_size"] == [H, W] and rec["image_size"] == TINY_IMAGE_SIZE
    expected = record_for_mask(cv2.imread(str(files["mask"]), cv2.IMREAD_GRAYSCALE) > 127, TINY_IMAGE_SIZE)
    np.testing.assert_allclose(rec["crop"]["box"], expected.box)
    assert 0.0 <= rec["mask_iou"] <= 1.0
    assert set(rec["files"]) >= {"obj", "mtl", "texture", "glb", "overlay", "side", "json"}


def test_overlay_lies_where_the_json_camera_projects_the_mesh(files):
    """The JSON camera and crop put the mesh at frame pixels where the overlay changed the input."""
    rec = json.loads((files["out"] / "bird.json").read_text())
    mesh = trimesh.load(files["out"] / "bird.mesh.obj", force="mesh", process=False)
    cam = WeakPerspectiveCamera.from_vector(torch.tensor([rec["camera"]["vector"]]), rec["camera"]["z_offset"])
    ndc = cam.transform(torch.as_tensor(mesh.vertices, dtype=torch.float32)[None])[0, :, :2].numpy()
    crop = CropRecord.from_dict(rec["crop"])
    frame = crop.to_frame(ndc_to_crop_pixels(ndc, crop.size))
    image = cv2.imread(str(files["image"])).astype(int)
    overlay = cv2.imread(str(files["out"] / "bird.overlay.png")).astype(int)
    cx, cy = np.round(frame.mean(0)).astype(int)
    assert np.abs(overlay[cy, cx] - image[cy, cx]).sum() > 30
    lo, hi = frame.min(0) - 3, frame.max(0) + 3
    ys, xs = np.mgrid[0:H, 0:W]
    outside = (xs < lo[0]) | (xs > hi[0]) | (ys < lo[1]) | (ys > hi[1])
    assert outside.any() and np.abs(overlay - image).sum(-1)[outside].max() <= 1


def test_crop_rule_for_mask_box_and_whole_image():
    rgb = np.zeros((H, W, 3), np.uint8)
    mask = np.zeros((H, W), bool)
    mask[10:30, 50:100] = True
    rec, source = crop_for(InputImage(None, rgb, mask=mask), 64)
    assert source == "mask" and rec.box == record_for_mask(mask, 64).box
    rec, source = crop_for(InputImage(None, rgb, box=(49.5, 9.5, 99.5, 29.5)), 64)
    assert source == "box" and rec.box == record_for_bbox((49.5, 9.5, 99.5, 29.5), 64, (H, W)).box
    assert rec.box == pytest.approx(record_for_mask(mask, 64).box)  # a mask's tight box frames as that box
    rec, source = crop_for(InputImage(None, rgb), 64)
    assert source == "image" and rec.box == pytest.approx((-0.5, -25.5, 139.5, 114.5))  # square of side max(H, W)
    assert rec.frame_size == (H, W) and rec.size == 64


def test_a_cutout_with_alpha_is_its_own_mask(files, tmp_path):
    image, mask = cv2.imread(str(files["image"])), cv2.imread(str(files["mask"]), cv2.IMREAD_GRAYSCALE)
    cutout, opaque = tmp_path / "cutout.png", tmp_path / "opaque.png"
    cv2.imwrite(str(cutout), np.dstack([image, mask]))
    cv2.imwrite(str(opaque), np.dstack([image, np.full_like(mask, 255)]))  # alpha that marks everything
    a, b, c = read_inputs([cutout, opaque, files["image"]])
    assert a.mask_source == "alpha" and np.array_equal(a.mask, mask > 127)
    assert b.mask is None and c.mask is None  # framed as the whole image
    assert crop_for(a, 64) == (record_for_mask(mask > 127, 64), "alpha")
    (d,) = read_inputs([cutout], boxes=["0,0,10,10"])  # a box given wins
    assert d.mask is None and d.box == (0.0, 0.0, 10.0, 10.0)


def test_camera_hypotheses_keep_the_best_fitting_azimuth(files):
    from vmr.model.camera_offset import azimuth_quaternion, with_camera_offset

    rgb = cv2.imread(str(files["image"]))[..., ::-1].copy()
    mask = cv2.imread(str(files["mask"]), cv2.IMREAD_GRAYSCALE) > 127
    model = load_predictor_model(files["model"])
    plain = Predictor(model, PredictConfig(renderer="torch", side_size=64))
    four = Predictor(model, PredictConfig(renderer="torch", side_size=64, camera_hypotheses=4))
    base = plain.predict(InputImage(files["image"], rgb, mask=mask))
    pred = four.predict(InputImage(files["image"], rgb, mask=mask))
    h = pred.extras["camera_hypotheses"]
    assert h["azimuth_degrees"] == [0.0, 90.0, 180.0, 270.0] and h["mask_iou"][0] == pytest.approx(base.mask_iou)
    assert pred.mask_iou == pytest.approx(max(h["mask_iou"])) and h["kept_degrees"] == 90.0 * int(np.argmax(h["mask_iou"]))
    record, _ = crop_for(InputImage(files["image"], rgb, mask=mask), four.image_size)
    rec, _ = four.reconstruct(record.crop_image(rgb))
    turned = with_camera_offset(rec, azimuth_quaternion(h["kept_degrees"]))
    np.testing.assert_allclose(pred.camera, turned.prediction.cam[0].numpy(), atol=1e-6)  # the kept camera is written
    with pytest.raises(ValueError, match="scored against a mask"):
        four.predict(InputImage(files["image"], rgb))


def test_box_crop_through_the_predictor(predictor, files):
    rgb = cv2.imread(str(files["image"]))[..., ::-1].copy()
    box = (CENTRE[0] - RADIUS - 0.5, CENTRE[1] - RADIUS - 0.5, CENTRE[0] + RADIUS + 0.5, CENTRE[1] + RADIUS + 0.5)
    pred = predictor.predict(InputImage(files["image"], rgb, box=box))
    assert pred.source == "box" and pred.crop.shape == (TINY_IMAGE_SIZE, TINY_IMAGE_SIZE, 3)
    assert pred.overlay.shape == (H, W, 3) and pred.side.shape == (64, 64, 3) and pred.mask_iou is None
    assert pred.verts.shape == (162, 3) and pred.camera.shape == (7,)


def test_uv_texture_of_an_identity_flow_is_the_crop():
    """A flow pointing every UV pixel at the same pixel of the crop returns the crop itself."""
    h, w = 8, 16
    flow = uv_pixel_centres(h, w).permute(2, 0, 1)[None]  # (1, 2, h, w) grid coordinates of the pixel centres
    crop = torch.rand(1, 3, h, w)
    torch.testing.assert_close(uv_texture(flow, crop, (h, w)), crop, atol=1e-6, rtol=0)


def test_paste_render_through_the_crop_record():
    frame = np.full((40, 60, 3), 100, np.uint8)
    rec = record_for_bbox((9.5, 4.5, 29.5, 24.5), 20, (40, 60), padding=0.0)  # crop pixel = frame pixel - (10, 5)
    rgba = np.zeros((20, 20, 4), np.float32)
    rgba[5:10, 5:10] = (1.0, 0.0, 0.0, 1.0)
    out = paste_render(frame, rgba, rec, opacity=0.5)
    np.testing.assert_array_equal(out[11, 16], [178, 50, 50])  # crop (6, 6): 100 / 2 + 255 / 2 (red)
    np.testing.assert_array_equal(out[30, 40], [100, 100, 100])  # outside the render
    with pytest.raises(ValueError, match="render of shape"):
        paste_render(frame, rgba[:10], rec, 0.5)


def test_overlay_view_shows_the_crop_camera_image():
    rec = record_for_bbox((20.0, 10.0, 60.0, 50.0), 32, (80, 100))
    cam = WeakPerspectiveCamera(torch.tensor([0.8]), torch.tensor([[0.1, -0.2]]), torch.tensor([[0.9, 0.1, 0.3, 0.2]]))
    grown, cam2 = overlay_view(rec, cam, PredictConfig(overlay_margin=2.0, overlay_max_size=512))
    assert grown.box[2] - grown.box[0] == pytest.approx(2 * (rec.box[2] - rec.box[0]))
    pts = torch.randn(1, 20, 3)
    a = rec.to_frame(ndc_to_crop_pixels(cam.transform(pts)[0, :, :2].numpy(), rec.size))
    b = grown.to_frame(ndc_to_crop_pixels(cam2.transform(pts)[0, :, :2].numpy(), grown.size))
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_unique_stems():
    assert unique_stems(["a/x.png", "b/x.jpg", "y.png", "c/x.png"]) == ["x", "x_1", "y", "x_2"]


def test_errors_are_one_line(files, tmp_path, capsys, monkeypatch):
    model, image, mask = files["model"], files["image"], files["mask"]
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not an image")
    small = tmp_path / "small_mask.png"
    cv2.imwrite(str(small), np.zeros((10, 10), np.uint8))
    cases = [
        (["--checkpoint", tmp_path / "none.pt", image], "none.pt: no such file"),
        (["--checkpoint", model, tmp_path / "missing.png"], "missing.png: no such file"),
        (["--checkpoint", model, bad], "cannot read image"),
        (["--checkpoint", model, tmp_path], "is a folder"),
        (["--checkpoint", model, image, "--box", "5000,5000,6000,6000"], "lies outside image"),
        (["--checkpoint", model, image, "--mask", small], "must match"),
        (["--checkpoint", model, image, "--mask", mask, mask], "2 masks for 1 images"),
        (["--checkpoint", bad, image], "cannot load a model"),
    ]
    for argv, message in cases:
        capsys.readouterr()
        assert run_vmr(["predict", *argv, "--out", tmp_path / "o", "--renderer", "torch"], add_predict_command,
                       monkeypatch) == 2  # fmt: skip
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("vmr predict: error:") and message in err, err
    assert not (tmp_path / "o").exists()  # inputs are checked before anything is written


def test_missing_shipped_model_names_the_file_and_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError) as exc:
        resolve_model_path(category="bird", root=tmp_path)
    assert str(tmp_path / "models" / "bird.pt") in str(exc.value) and "--checkpoint" in str(exc.value)
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "quadruped.pt").write_bytes(b"")
    assert resolve_model_path(category="quadruped", root=tmp_path) == tmp_path / "models" / "quadruped.pt"
    with pytest.raises(ValueError, match="exactly one"):
        resolve_model_path()


def test_bad_arguments():
    with pytest.raises(ValueError, match="--box"):
        read_inputs(["x.png"], boxes=["1,2,3"])
    with pytest.raises(ValueError, match="--box"):
        read_inputs(["x.png"], boxes=["5,5,1,1"])
    with pytest.raises(ValueError, match="not both"):
        read_inputs(["x.png"], masks=["m.png"], boxes=["0,0,1,1"])
    with pytest.raises(ValueError, match="overlay_opacity"):
        PredictConfig(overlay_opacity=2.0)


def test_side_camera_shows_the_left_side_head_to_the_left():
    verts = torch.tensor([[[0.0, 0.0, 2.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.5, 0.0]]])
    cam = side_camera(verts, z_offset=10.0, fill=0.85)
    p = cam.transform(verts)[0]
    assert p[0, 0] < p[1, 0]  # the head (+z) is left of the tail
    assert p[2, 2] < p[3, 2]  # the left side (+x) is nearer the viewer
    assert float(p[:, 0].max() - p[:, 0].min()) == pytest.approx(2 * 0.85, abs=1e-5)  # the longer side fills 85 %
    assert float(p[:, 0].max() + p[:, 0].min()) == pytest.approx(0.0, abs=1e-5)  # centred


def test_exported_texture_gives_the_model_texel_colours(predictor, files, tmp_path):
    """OBJ / GLB read back: each texel centre, at its face's interpolated texture coordinate, takes from the
    texture image the colour the model renders there (not the v-flipped or u-mirrored one)."""
    import torch.nn.functional as F

    from renderers.textures import texel_barycentrics

    rgb = cv2.imread(str(files["image"]))[..., ::-1].copy()
    mask = cv2.imread(str(files["mask"]), cv2.IMREAD_GRAYSCALE) > 127
    pred = predictor.predict(InputImage(files["image"], rgb, mask=mask))
    rec, image = predictor.reconstruct(pred.crop)
    reference = rec.texture(image)[0]  # (F, T, 3) what the renderer gets
    predictor.write(pred, tmp_path, "x")
    bary = texel_barycentrics(predictor.model.texels_per_side, torch.float32)
    for name in ("x.mesh.obj", "x.mesh.glb"):
        mesh = trimesh.load(tmp_path / name, force="mesh", process=False)
        material = mesh.visual.material
        img = material.image if hasattr(material, "image") else material.baseColorTexture
        tex = torch.tensor(np.array(img.convert("RGB")), dtype=torch.float32).permute(2, 0, 1)[None] / 255
        corner_vt = torch.tensor(mesh.visual.uv[mesh.faces], dtype=torch.float32)  # (F, 3, 2) OBJ convention
        vt = torch.einsum("tc,fcx->ftx", bary, corner_vt)

        def error(vt, tex=tex):  # OBJ vt: origin bottom left, u repeats across the seam
            grid = torch.stack((2 * (vt[..., 0] % 1.0) - 1, 1 - 2 * vt[..., 1]), -1)[None]
            got = F.grid_sample(tex, grid, align_corners=False, padding_mode="border")[0].permute(1, 2, 0)
            return float((got - reference).abs().mean())

        good = error(vt)
        flipped = error(torch.stack((vt[..., 0], 1 - vt[..., 1]), -1))
        mirrored = error(torch.stack((1 - vt[..., 0], vt[..., 1]), -1))
        assert good < 0.03 and good < 0.25 * min(flipped, mirrored), (name, good, flipped, mirrored)
