"""``vmr evaluate-video`` (the Table 2 harness) on a tiny rendered video: its rows, its scores against an
independent recomputation, and its errors."""

import json

import numpy as np
import pytest
import torch

from tests.model.tiny import run_vmr, tiny_model, write_tiny_model
from vmr.adapt.adapt import CHECKPOINT
from vmr.adapt.config import AdaptConfig
from vmr.adapt.harness import (
    INVARIANCE_LOSSES,
    add_evaluate_video_command,
    parse_checkpoint,
    rendered_truth,
    score_predictions,
    untuned_predictions,
    withheld_positions,
    without_invariance,
)
from vmr.adapt.outputs import rendered_silhouettes
from vmr.checkpoint import load_checkpoint
from vmr.eval.chamfer import ChamferProtocol, chamfer_distance
from vmr.eval.video import jaccard

FRAMES = 7
POINTS = 300


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    from vmr.data.video import VideoConfig, write_video

    root = tmp_path_factory.mktemp("harness")
    cfg = VideoConfig(asset="procedural/bird@3", frames=FRAMES, size=64, seed=3, renderer="fast", background="solid",
                      eval_every=3)
    write_video(cfg, root / "video", progress=False, mp4=False)
    return root


def test_scores_match_an_independent_recomputation(video):
    from vmr.data import RenderedVideo

    truth = rendered_truth(video / "video")
    assert truth.chamfer_frames == (0, 3, 6) and truth.gt_verts.shape[0] == FRAMES
    items = RenderedVideo(video / "video", ground_truth=False)
    images = torch.stack([items[i]["image"] for i in range(FRAMES)])
    model = tiny_model()
    preds = untuned_predictions(model, images)
    withheld = withheld_positions(truth, 5)
    assert withheld == [2]
    s = score_predictions(model, preds, truth, withheld, "torch", float(model.z_offset), False,
                          ChamferProtocol(num_points=POINTS))
    sil = rendered_silhouettes(preds, model.faces, 64, "torch", float(model.z_offset))
    j = jaccard(sil.numpy(), truth.masks.numpy())
    assert s["jf_frame"] == "crop" and s["jf_protocol"] == "interpolation"
    assert s["J"] == pytest.approx(j[2]) and s["J_all"] == pytest.approx(j.mean())
    cd = chamfer_distance(preds.verts[3].numpy(), model.faces.numpy(), truth.gt_verts[3], truth.gt_faces,
                          ChamferProtocol(num_points=POINTS))
    assert s["chamfer"]["per_frame"][1]["pred_to_gt"] == pytest.approx(cd.pred_to_gt, rel=1e-4)
    assert s["pck"] is None and "keypoints" in s["pck_note"]  # the tiny model defines none
    assert s["consistency"]["gt"]["second_difference"] > 0
    with pytest.raises(ValueError, match="no prediction"):
        preds.done[0] = False
        score_predictions(model, preds, truth, withheld, "torch", float(model.z_offset), False)


def test_without_invariance_switches_off_exactly_those_losses():
    cfg = without_invariance(AdaptConfig())
    active = cfg.weights.active()
    assert not set(INVARIANCE_LOSSES) & set(active)
    assert set(active) == {"mask", "texture", "laplacian", "arap"}


def test_evaluate_video_command_rows(video, monkeypatch, capsys):
    a = write_tiny_model(video / "a.pt", seed=0)
    b = write_tiny_model(video / "b.pt", seed=1)
    out = video / "eval"
    argv = ["evaluate-video", "--checkpoint", f"cmr={a}", "--checkpoint", f"acmr={b}", "--video", video / "video",
            "--out", out, "--window", FRAMES, "--stride", FRAMES, "--iterations", 1, "--batch-size", 2,
            "--chamfer-points", POINTS, "--quiet"]  # the default renderer: auto
    assert run_vmr(argv, add_evaluate_video_command, monkeypatch) == 0
    printed = capsys.readouterr().out
    result = json.loads((out / "evaluate_video.json").read_text())
    rows = [r["row"] for r in result["rows"]]
    assert rows == ["cmr, per frame (no tuning)", "acmr, per frame (no tuning)",
                    "acmr, tuned without invariance losses", "acmr, tuned with all losses"]
    table = (out / "table.md").read_text()
    assert table.strip() in printed
    assert all(r in table for r in rows) and "ground truth's own motion" in table
    for r in result["rows"]:
        assert 0 <= r["J"] <= 1 and r["chamfer"]["pred_to_gt"] > 0 and r["chamfer"]["frames"] == [0, 3, 6]
    # the untuned acmr row is the model per frame, and tuning changed the meshes
    untuned, tuned = result["rows"][1], result["rows"][3]
    assert tuned["part_loss"] != "off (weight 0)" and result["rows"][2]["part_loss"] == "off (weight 0)"
    assert not np.isclose(untuned["consistency"]["pred"]["second_difference"],
                          tuned["consistency"]["pred"]["second_difference"], rtol=0, atol=1e-9)


def test_bad_checkpoint_arguments(video, monkeypatch, capsys):
    assert parse_checkpoint("stage1=/x/y.pt") == ("stage1", "/x/y.pt")
    assert parse_checkpoint("/x/acmr.pt") == ("acmr", "/x/acmr.pt")
    with pytest.raises(ValueError, match="NAME=PATH"):
        parse_checkpoint("=y.pt")
    a = write_tiny_model(video / "dup.pt")
    argv = ["evaluate-video", "--checkpoint", f"m={a}", "--checkpoint", f"m={a}", "--video", video / "video",
            "--quiet"]
    assert run_vmr(argv, add_evaluate_video_command, monkeypatch) == 2
    assert "repeat" in capsys.readouterr().err
    argv = ["evaluate-video", "--checkpoint", video / "missing.pt", "--video", video / "video", "--quiet"]
    assert run_vmr(argv, add_evaluate_video_command, monkeypatch) == 2
    assert "missing.pt" in capsys.readouterr().err


def test_keypoint_pck_scores_the_models_keypoints_where_the_video_has_them(video):
    """With an identity camera the model's keypoint vertices project to their own (x, y): placed on
    the ground-truth keypoints PCK is 1, moved 0.5 NDC away (beyond 0.1 x any box side here) it is 0."""
    from vmr.adapt.harness import keypoint_pck
    from vmr.data import RenderedVideo

    truth = rendered_truth(video / "video")
    assert truth.keypoints is not None and bool(truth.has_keypoints.any())
    items = RenderedVideo(video / "video", ground_truth=False)
    images = torch.stack([items[i]["image"] for i in range(FRAMES)])
    model = tiny_model()
    k = truth.keypoints.shape[1]
    assert keypoint_pck(model, untuned_predictions(model, images), truth, float(model.z_offset))["pck"] is None
    kv = torch.arange(k) * 3  # distinct template vertices
    model.set_keypoint_vertices(kv)
    preds = untuned_predictions(model, images)
    preds.cam[:] = torch.tensor([1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    z = float(model.z_offset)
    probe = preds.verts[:1]
    assert torch.allclose(preds.camera(z, slice(0, 1)).transform(probe)[..., :2], probe[..., :2], atol=1e-6)
    preds.verts[:, kv, :2] = truth.keypoints[..., :2]
    assert keypoint_pck(model, preds, truth, z)["pck"] == pytest.approx(1.0)
    preds.verts[:, kv, 0] += 0.5
    assert keypoint_pck(model, preds, truth, z)["pck"] == pytest.approx(0.0)
    model.set_keypoint_vertices(kv[:-1])
    assert keypoint_pck(model, preds, truth, z)["pck"] is None  # K differs from the video's



def test_the_anchor_and_also_rows_come_only_when_asked_and_only_they_have_their_changes(video, monkeypatch):
    a = write_tiny_model(video / "anchor.pt", seed=0)
    out = video / "eval_anchor"
    argv = ["evaluate-video", "--checkpoint", f"acmr-vid={a}", "--video", video / "video", "--out", out,
            "--window", FRAMES, "--stride", FRAMES, "--iterations", 1, "--batch-size", 2, "--renderer", "torch",
            "--chamfer-points", POINTS, "--coefficient-anchor", 10, "--also", "arap=0,deform_lr_scale=3", "--quiet"]
    assert run_vmr(argv, add_evaluate_video_command, monkeypatch) == 0
    result = json.loads((out / "evaluate_video.json").read_text())
    assert [r["tuned"] for r in result["rows"]] == ["no", "no invariance", "all", "anchor", "extra 0"]
    assert result["rows"][3]["row"] == "acmr-vid, tuned with all losses + coefficient anchor 10"
    assert result["rows"][4]["row"] == "acmr-vid, tuned with all losses + arap=0,deform_lr_scale=3"
    assert result["config"]["weights"]["coefficient_anchor"] == 0.0 and result["anchor"] == 10  # paper rows, anchor row
    used = {key: load_checkpoint(out / f"tuned_{key}" / CHECKPOINT)["config"] for key in ("all", "extra_0")}
    assert (used["all"]["weights"]["arap"], used["all"]["deform_lr_scale"]) == (2.0, 1.0)
    assert (used["extra_0"]["weights"]["arap"], used["extra_0"]["deform_lr_scale"]) == (0.0, 3.0)
    assert used["extra_0"]["weights"]["coefficient_anchor"] == 0.0


def test_a_negative_anchor_is_refused(video):
    from vmr.adapt.harness import evaluate_video

    with pytest.raises(ValueError, match="anchor=-1"):
        evaluate_video([("m", tiny_model())], [], None, AdaptConfig(), video / "x", anchor=-1)
    with pytest.raises(ValueError, match="unknown name 'arapp'"):  # a misspelt --also fails before any work
        evaluate_video([("m", tiny_model())], [], None, AdaptConfig(), video / "x", extra=("arapp=0",))
