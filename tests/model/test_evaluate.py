"""vmr evaluate: metrics per group and asset, agreement with validation, dV zeroed, PCK rule, CLI, errors."""

import argparse
import copy
import dataclasses
import json

import numpy as np
import pytest
import torch

from tests.model.tiny import TINY_IMAGE_SIZE, run_vmr, tiny_model
from vmr.data import CollectionConfig, write_collection
from vmr.eval.chamfer import ChamferProtocol
from vmr.eval.iou import silhouette_masks
from vmr.model.evaluate import EvaluateConfig, ImageScore, add_evaluate_command, evaluate, summarize
from vmr.model.images import load_images
from vmr.model.io import save_model
from vmr.model.objective import Objective, ObjectiveConfig
from vmr.model.validation import evaluate_images

HELD_OUT = "procedural/bird@1"
NUM_KEYPOINTS = 14  # the bird keypoints


def _model_with_keypoints():
    model = tiny_model()
    model.set_keypoint_vertices(torch.arange(NUM_KEYPOINTS) * 11)  # any 14 template vertices
    return model


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluate")
    cfg = CollectionConfig(assets=["procedural/bird", HELD_OUT], hold_out=["bird@1"], n=6, size=TINY_IMAGE_SIZE,
                           renderer="fast", background="solid")  # fmt: skip
    write_collection(cfg, root / "coll", progress=False)
    model = _model_with_keypoints()
    path = save_model(root / "tiny.pt", model, {"image_size": TINY_IMAGE_SIZE}, half=False)
    return {"root": root, "data": root / "coll", "model": model, "path": path}


def _run(argv, capsys):
    parser = argparse.ArgumentParser(prog="vmr")
    add_evaluate_command(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["evaluate", *map(str, argv)])
    capsys.readouterr()
    rc = args.func(args)
    return rc, capsys.readouterr()


def test_cli_table_and_json(setup, capsys):
    out = setup["root"] / "result.json"
    argv = ["--checkpoint", setup["path"], "--data", setup["data"], "--split", "all", "--json", out,
            "--renderer", "torch", "--chamfer-every", "2", "--chamfer-points", "500", "--quiet"]  # fmt: skip
    rc, cap = _run(argv, capsys)
    assert rc == 0, cap.err
    assert "IoU hard" in cap.out and HELD_OUT in cap.out and "held_out" in cap.out
    res = json.loads(out.read_text())
    assert res["variant"] == "full" and res["held_out_assets"] == [HELD_OUT] and res["image_size"] == TINY_IMAGE_SIZE
    groups = res["groups"]
    assert groups["all"]["images"] == 6 and groups["seen"]["images"] + groups["held_out"]["images"] == 6
    assert set(res["assets"]) == {"procedural/bird", HELD_OUT}
    assert len(res["images"]) == 6 and groups["all"]["chamfer_images"] == 3  # images 0, 2, 4
    assert [im["chamfer"] is not None for im in res["images"]] == [True, False] * 3
    for m in [*groups.values(), *res["assets"].values()]:
        assert 0.0 <= m["iou"] <= 1.0 and 0.0 <= m["iou_hard"] <= 1.0
        assert m["pck"] is None or 0.0 <= m["pck"] <= 1.0
        if m["chamfer_images"]:
            assert m["chamfer_symmetric"] > 0 and m["chamfer_pred_to_gt"] > 0
    assert set(groups["all"]["pck_per_keypoint"]) >= {"beak", "tail"}
    assert res["chamfer_protocol"]["num_points"] == 500


def test_iou_and_pck_agree_with_training_validation(setup):
    """The evaluation's pooled IoU and PCK equal vmr.model.validation's on the same images (another code path)."""
    model = setup["model"]
    res = evaluate(model, setup["data"], EvaluateConfig(split="all", renderer="torch", chamfer_every=0), progress=False)
    images = load_images(setup["data"], split="all", progress=False)
    objective = Objective(ObjectiveConfig(renderer="torch"), model, images.size, "cpu")
    ref = evaluate_images(model, objective, images, "cpu")
    assert res["groups"]["all"]["iou"] == pytest.approx(ref["iou"], abs=1e-6)
    assert res["groups"]["all"]["iou_hard"] == pytest.approx(ref["iou_hard"], abs=1e-6)
    if np.isnan(ref["pck"]):
        assert res["groups"]["all"]["pck"] is None
    else:
        assert res["groups"]["all"]["pck"] == pytest.approx(ref["pck"], abs=1e-6)
    assert res["groups"]["all"]["chamfer_images"] == 0 and res["groups"]["all"]["chamfer_symmetric"] is None


def test_validation_iou_hard_scores_the_mesh_not_the_soft_silhouette(setup):
    """Against masks that are the model's own hard silhouettes, iou_hard is 1; the soft silhouette at the
    training sigma spills past the mesh's edge, so the soft iou is below 1."""
    model = setup["model"].eval()
    images = load_images(setup["data"], split="all", progress=False)
    objective = Objective(ObjectiveConfig(renderer="torch"), model, images.size, "cpu")
    with torch.no_grad():
        rec = model(images.batch(torch.arange(len(images)), device="cpu")["image"])
        own = silhouette_masks(rec.verts, model.faces, rec.camera, images.size, "torch")
    assert own.any(), "the tiny model's meshes must cover some pixels"
    got = evaluate_images(model, objective, dataclasses.replace(images, masks=own), "cpu")
    assert got["iou_hard"] == pytest.approx(1.0)
    assert got["iou"] < 0.99


def test_zero_dv_is_the_model_without_deformation(setup):
    bent = _model_with_keypoints()
    with torch.no_grad():
        bent.net.deform.linear.bias.copy_(0.2 * torch.sin(torch.arange(bent.net.deform.linear.bias.numel()) * 0.7))
    flat = copy.deepcopy(bent)
    with torch.no_grad():
        flat.net.deform.linear.weight.zero_()
        flat.net.deform.linear.bias.zero_()
    cfg = EvaluateConfig(split="all", renderer="torch", chamfer_every=6,
                         chamfer=ChamferProtocol(num_points=400, yaw_starts=1))  # fmt: skip
    zero = evaluate(bent, setup["data"], dataclasses.replace(cfg, zero_dv=True), progress=False)
    plain = evaluate(flat, setup["data"], cfg, progress=False)
    full = evaluate(bent, setup["data"], cfg, progress=False)
    assert zero["variant"] == "zero_dv" and full["variant"] == "full"
    z, p, f = ([im["iou"] for im in r["images"]] for r in (zero, plain, full))
    np.testing.assert_allclose(z, p, atol=1e-9)
    assert [im["chamfer"] for im in zero["images"]] == [im["chamfer"] for im in plain["images"]]
    assert np.abs(np.subtract(z, f)).max() > 1e-3  # the perturbed dV changes the silhouettes


def test_pck_rule_and_group_summary():
    """Keypoint 0 correct in 2 of 2 images, keypoint 1 in 1 of 2, keypoint 2 never visible: PCK = (1 + 0.5) / 2."""
    side = 0.5  # threshold 0.1 * 0.5 = 0.05 NDC
    target = np.zeros((3, 2))

    def score(offsets, visible, iou, chamfer=None):
        proj = target + np.array([[d, 0.0] for d in offsets])
        return ImageScore("x", "a", iou, iou - 0.1, proj, target, np.array(visible), side, chamfer)

    scores = [score([0.049, 0.049, 0.0], [True, True, False], 0.5, {"pred_to_gt": 0.1, "gt_to_pred": 0.3,
                                                                   "symmetric": 0.2}),  # fmt: skip
              score([0.0, 0.051, 0.0], [True, True, False], 0.7)]
    m = summarize(scores, ["k0", "k1", "k2"], alpha=0.1)
    assert m["pck"] == pytest.approx(0.75)
    assert m["pck_per_keypoint"] == {"k0": 1.0, "k1": 0.5, "k2": None}
    assert m["iou"] == pytest.approx(0.6) and m["images"] == 2
    assert m["iou_hard"] == pytest.approx(0.5)
    assert m["chamfer_images"] == 1 and m["chamfer_symmetric"] == pytest.approx(0.2)
    assert scores[1].to_dict(0.1)["keypoints_correct"] == 1


def test_errors_are_one_line(setup, tmp_path, capsys, monkeypatch):
    cases = [
        (["--checkpoint", tmp_path / "none.pt", "--data", setup["data"]], "none.pt: no such file"),
        (["--checkpoint", setup["path"], "--data", tmp_path], "no index.json"),
        (["--checkpoint", setup["path"], "--data", setup["data"], "--batch-size", "0"], "batch_size"),
    ]
    for argv, message in cases:
        capsys.readouterr()
        rc = run_vmr(["evaluate", *argv, "--renderer", "torch", "--quiet"], add_evaluate_command, monkeypatch)
        cap = capsys.readouterr()
        assert rc == 2 and cap.err.count("\n") == 1 and cap.err.startswith("vmr evaluate: error:"), cap.err
        assert message in cap.err, cap.err


def test_a_model_of_other_keypoints_is_refused(setup, tmp_path):
    from vmr.data.keypoints import KEYPOINT_NAMES

    model = _model_with_keypoints()
    model.meta = {"category": "quadruped", "keypoint_names": list(KEYPOINT_NAMES["quadruped"])[:NUM_KEYPOINTS]}
    with pytest.raises(ValueError, match="a model of another category"):
        evaluate(model, setup["data"], EvaluateConfig(renderer="torch"), progress=False)
    model.meta = {"category": "bird", "keypoint_names": list(KEYPOINT_NAMES["bird"])}
    assert evaluate(model, setup["data"], EvaluateConfig(renderer="torch", chamfer_every=0), progress=False)["groups"]
