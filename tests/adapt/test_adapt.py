"""The adaptation loop: exact resume after Ctrl-C, withheld frames never in a batch, camera hypotheses, offsets."""

import dataclasses
import math

import pytest
import torch

from renderers.cameras import WeakPerspectiveCamera, quaternion_to_matrix
from tests.adapt.synthetic import write_video
from tests.model.tiny import tiny_model
from vmr.adapt.adapt import (
    AdaptInterrupted,
    FramePredictions,
    VideoFrames,
    _Run,
    adapt,
    azimuth_quaternion,
    predict_frames,
    score_hypotheses,
    with_camera_offset,
)
from vmr.adapt.config import AdaptConfig
from vmr.data import RealVideo
from vmr.model.model import Reconstruction
from vmr.model.network import Prediction
from vmr.model.objective import Objective, ObjectiveConfig

S = 64
SMALL = AdaptConfig(window_size=4, stride=2, iterations=2, batch_size=2, renderer="torch")


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    frames, masks, _ = write_video(tmp_path_factory.mktemp("video"), 6)
    return RealVideo(frames, masks, size=S)


@pytest.fixture(scope="module")
def full(video, tmp_path_factory):
    """An uninterrupted run (its folder: ``full.out``)."""
    return adapt(tiny_model(), video, SMALL, tmp_path_factory.mktemp("full"), progress=False, write=False)


def test_resume_after_ctrl_c_ends_as_the_uninterrupted_run(video, full, tmp_path):
    assert [(w.start, w.stop) for w in full.windows] == [(0, 4), (2, 6)]
    assert full.part_loss.startswith("stripes")  # every loss ran, the part loss included
    assert {"mask", "texture", "laplacian", "arap", "texture_invariance", "base_invariance", "part"} <= set(full.log[0])

    def stop(window, iteration, logged):
        if (window, iteration) == (1, 0):
            raise KeyboardInterrupt

    with pytest.raises(AdaptInterrupted) as info:
        adapt(tiny_model(), video, SMALL, tmp_path / "cut", progress=False, write=False, callback=stop)
    assert info.value.checkpoint is not None and info.value.checkpoint.exists()
    seen = []
    model = tiny_model()
    resumed = adapt(model, video, SMALL, tmp_path / "cut", resume=True, progress=False, write=False,
                    callback=lambda w, i, logged: seen.append((w, i)))
    assert seen == [(1, 0), (1, 1)]  # window 0 was not repeated; the unfinished window 1 was redone
    for name in ("verts", "cam", "beta", "flow", "done"):
        assert torch.equal(getattr(resumed.after, name), getattr(full.after, name)), name
        assert torch.equal(getattr(resumed.before, name), getattr(full.before, name)), name
    assert bool(full.after.done.all())
    assert resumed.azimuth == full.azimuth and resumed.hypothesis_scores == full.hypothesis_scores
    drop = {"seconds"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in resumed.log] == \
        [{k: v for k, v in r.items() if k not in drop} for r in full.log]
    assert not torch.equal(full.after.verts, full.before.verts)  # adaptation changed something


def test_a_spent_time_budget_cuts_the_window_and_later_windows_only_predict(video, full, tmp_path):
    assert full.budget == {"time_budget_s": None, "hit": False, "first_cut_window": None, "iterations": 4,
                           "planned_iterations": 4}
    clock = [0.0]  # a fake clock: one second per iteration

    def tick(window, iteration, logged):
        seen.append((window, iteration))
        clock[0] += 1.0

    seen = []
    cfg = dataclasses.replace(SMALL, iterations=3)
    model = tiny_model()
    result = adapt(model, video, cfg, tmp_path, progress=False, write=False, callback=tick, time_budget=1.5,
                   clock=lambda: clock[0])
    assert seen == [(0, 0), (0, 1)]  # the checks at t = 0 and 1 pass, the one at t = 2 stops window 0
    assert [(r["iterations"], r["planned_iterations"], r["budget_stop"]) for r in result.log] == \
        [(2, 3, True), (0, 3, True)]
    assert result.budget == {"time_budget_s": 1.5, "hit": True, "first_cut_window": 0, "iterations": 2,
                             "planned_iterations": 6}
    assert bool(result.after.done.all())  # every frame still has an adapted prediction
    assert not torch.equal(result.after.verts, result.before.verts)  # the two iterations ran
    again = FramePredictions.empty(len(video), model)
    predict_frames(model, result.frames.images, range(len(video)), None if result.azimuth == 0 else
                   azimuth_quaternion(result.azimuth), torch.device("cpu"), again)
    for name in ("verts", "cam", "beta"):  # no iteration after the budget ran out: one set of weights for all
        torch.testing.assert_close(getattr(result.after, name), getattr(again, name))
    with pytest.raises(ValueError, match="time_budget"):
        adapt(tiny_model(), video, cfg, tmp_path / "bad", progress=False, write=False, time_budget=-1.0)


def test_resume_refuses_other_settings_or_another_video(video, full):
    from vmr.errors import CheckpointError

    with pytest.raises(CheckpointError, match="iterations"):
        adapt(tiny_model(), video, dataclasses.replace(SMALL, iterations=3), full.out, resume=True, progress=False,
              write=False)
    with pytest.raises(CheckpointError, match="another video"):
        adapt(tiny_model(), [video[i] for i in range(5)], SMALL, full.out, resume=True, progress=False, write=False)


def test_a_batchnorm_model_is_tuned_in_train_mode(video, tmp_path):
    from vmr.adapt.config import AdaptWeights
    from vmr.model.model import CategoryModel
    from vmr.model.network import ModelConfig
    from vmr.model.template import icosphere_template

    torch.manual_seed(0)
    template = icosphere_template(2)
    model = CategoryModel(ModelConfig(norm="batch", num_vertices=template.num_vertices, uv_size=(32, 64)), template,
                          texels_per_side=2).eval()
    bn = next(m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d))
    running = bn.running_mean.clone()
    cfg = dataclasses.replace(SMALL, window_size=2, stride=1, iterations=1, camera_hypotheses=1,
                              weights=AdaptWeights(texture=0, laplacian=0, arap=0, texture_invariance=0, part=0,
                                                   base_invariance=0))
    result = adapt(model, [video[0], video[1]], cfg, tmp_path, progress=False, write=False)
    assert not torch.equal(bn.running_mean, running)  # batch statistics were used and tracked: train() mode
    assert not model.training  # predictions are made in eval mode
    assert not torch.equal(result.after.cam, result.before.cam)


def test_withheld_frames_are_never_in_a_batch(video):
    items = [dict(video[i % len(video)], frame_index=i, id=f"{i:05d}") for i in range(13)]
    cfg = dataclasses.replace(SMALL, window_size=5, stride=2, batch_size=3).resolved()
    run = _Run(tiny_model(), VideoFrames.from_items(items), cfg, None)
    withheld = {2, 7, 12}
    assert set(torch.nonzero(run.withheld).reshape(-1).tolist()) == withheld
    drawn = set()
    for w in run.windows:
        for it in range(6):
            pick, perm = run.batch_of(w, it)
            assert not set(pick.tolist()) & withheld
            assert all(w.start <= p < w.stop for p in pick.tolist())
            assert perm is not None and not bool((perm == torch.arange(len(pick))).any())
            a, b = run.batch_of(w, it)
            assert torch.equal(a, pick) and torch.equal(b, perm)  # a function of (seed, window, iteration)
            drawn |= set(pick.tolist())
    assert drawn == set(range(13)) - withheld


def test_camera_offset_turns_the_mesh_about_y_before_the_camera():
    g = torch.Generator().manual_seed(0)
    verts = torch.randn(2, 10, 3, generator=g)
    cam = torch.cat((torch.tensor([[0.8, 0.1, -0.2], [1.1, 0.0, 0.3]]),
                     torch.nn.functional.normalize(torch.randn(2, 4, generator=g), dim=1)), 1)
    rec = Reconstruction(verts, verts, WeakPerspectiveCamera.from_vector(cam), None,
                         Prediction(None, None, None, cam, None), None)
    off = azimuth_quaternion(90.0)
    turned = with_camera_offset(rec, off)
    r_y = quaternion_to_matrix(off[None])[0]
    assert torch.allclose(r_y @ torch.tensor([0.0, 0.0, 1.0]), torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)
    expected = rec.camera.transform(verts @ r_y.T)
    assert torch.allclose(turned.camera.transform(verts), expected, atol=1e-5)
    assert torch.equal(turned.prediction.cam[:, :3], cam[:, :3])
    assert with_camera_offset(rec, None) is rec


class _Lopsided(torch.nn.Module):
    """A stand-in model: the same mesh (a sphere drawn out toward +x, less toward +z) and camera for every image,
    so that the silhouettes of the four azimuths differ."""

    def __init__(self, template):
        super().__init__()
        self.register_buffer("faces", template.faces.long())
        v = template.vertices.float() * torch.tensor([0.35, 0.35, 0.35])
        v[:, 0] = torch.where(v[:, 0] > 0, v[:, 0] * 4.0, v[:, 0])  # long toward +x, short toward -x
        v[:, 2] = torch.where(v[:, 2] > 0, v[:, 2] * 2.5, v[:, 2])  # longer toward +z than -z
        self.register_buffer("verts", v)

    def forward(self, images):
        b = images.shape[0]
        cam = torch.tensor([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]).expand(b, 7)
        verts = self.verts[None].expand(b, -1, -1)
        return Reconstruction(verts, verts, WeakPerspectiveCamera.from_vector(cam), None,
                              Prediction(None, verts * 0, None, cam, None), None)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_hypotheses_find_the_azimuth_that_explains_the_masks(k):
    from vmr.model.template import icosphere_template

    template = icosphere_template(2)
    model = _Lopsided(template)
    objective = Objective(ObjectiveConfig(renderer="torch"), tiny_model(), S)
    images = torch.zeros(2, 3, S, S)
    rec = with_camera_offset(model(images), azimuth_quaternion(90.0 * k))
    masks = (objective.silhouette(rec, model.faces) > 0.5).float()
    scores = score_hypotheses(model, objective, images, masks, 4, "cpu")
    assert max(range(4), key=scores.__getitem__) == k
    assert math.isclose(scores[k], 1.0, abs_tol=1e-9) and min(scores) < 0.8


def test_lr_warmup_ramps_over_the_runs_first_iterations():
    from vmr.adapt.adapt import lr_factor

    cfg = dataclasses.replace(SMALL, iterations=3, warmup_iterations=4)
    assert [lr_factor(cfg, w, i) for w in range(2) for i in range(3)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    fresh = dataclasses.replace(cfg, carry_adam_state=False)  # a fresh Adam per window: the ramp restarts
    assert [lr_factor(fresh, w, i) for w in range(2) for i in range(3)] == [0.25, 0.5, 0.75] * 2
    assert lr_factor(SMALL, 5, 1) == 1.0  # the paper's constant lr by default
    with pytest.raises(ValueError, match="warmup_iterations"):
        dataclasses.replace(SMALL, warmup_iterations=-1)


def test_optimizer_groups_follow_the_head_lr_scales_and_the_warmup(video):
    items = [video[i] for i in range(len(video))]
    cfg = dataclasses.replace(SMALL, camera_lr_scale=0.1, deform_lr_scale=10.0, warmup_iterations=4).resolved()
    run = _Run(tiny_model(), VideoFrames.from_items(items), cfg, None)
    camera = {id(p) for p in run.model.net.camera.parameters()}
    deform = {id(p) for p in run.model.net.deform.parameters()}
    groups = run.optimizer.param_groups
    assert len(groups) == 3
    assert {id(p) for p in groups[1]["params"]} == camera and {id(p) for p in groups[2]["params"]} == deform
    assert not {id(p) for p in groups[0]["params"]} & (camera | deform)
    every = {id(p) for p in run.model.parameters() if p.requires_grad}
    assert {id(p) for g in groups for p in g["params"]} == every  # each trainable parameter in one group
    run.step(run.windows[0], 1)  # iteration 1 of the run: factor 2 / 4
    assert [g["lr"] for g in groups] == pytest.approx([cfg.lr * 0.5, cfg.lr * 0.05, cfg.lr * 5.0])
    frozen_cfg = dataclasses.replace(cfg, camera_lr_scale=0.0, deform_lr_scale=0.0)
    frozen = _Run(tiny_model(), VideoFrames.from_items(items), frozen_cfg, None)
    tuned = {id(p) for g in frozen.optimizer.param_groups for p in g["params"]}
    heads = list(frozen.model.net.camera.parameters()) + list(frozen.model.net.deform.parameters())
    assert not tuned & {id(p) for p in heads} and len(frozen.optimizer.param_groups) == 1
    for name in ("camera_lr_scale", "deform_lr_scale"):
        with pytest.raises(ValueError, match=name):
            dataclasses.replace(SMALL, **{name: -1.0})


def _fake_rec(verts, cam, beta, flow):
    from types import SimpleNamespace

    return SimpleNamespace(verts=verts, prediction=SimpleNamespace(cam=cam, beta=beta, flow=flow))


def test_blend_is_the_running_weighted_mean_with_the_quaternion_sign_aligned():
    g = torch.Generator().manual_seed(0)
    n = 3
    preds = FramePredictions(torch.zeros(n, 5, 3), torch.zeros(n, 7), torch.zeros(n, 2), torch.zeros(n, 2, 4, 4),
                             torch.zeros(n, dtype=torch.bool), torch.zeros(n))
    pos = torch.arange(n)

    def rec():
        q = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
        cam = torch.cat((torch.rand(n, 1, generator=g) + 0.5, torch.randn(n, 2, generator=g), q), 1)
        return _fake_rec(torch.randn(n, 5, 3, generator=g), cam, torch.rand(n, 2, generator=g),
                         torch.randn(n, 2, 4, 4, generator=g))

    r1, r2 = rec(), rec()
    preds.blend(pos, r1, torch.ones(n))
    torch.testing.assert_close(preds.verts, r1.verts)  # blended once: exactly the prediction
    torch.testing.assert_close(preds.cam, r1.prediction.cam)
    r2.prediction.cam[0, 3:] = -r1.prediction.cam[0, 3:]  # frame 0: the same rotation, the other sign
    w = torch.tensor([1.0, 3.0, 1.0])
    preds.blend(pos, r2, w)
    share = (w / (1 + w)).view(-1, 1, 1)
    torch.testing.assert_close(preds.verts, (1 - share) * r1.verts + share * r2.verts)
    torch.testing.assert_close(preds.flow, (1 - share.view(-1, 1, 1, 1)) * r1.prediction.flow
                               + share.view(-1, 1, 1, 1) * r2.prediction.flow)
    torch.testing.assert_close(preds.cam[:, :3], (1 - share.view(-1, 1)) * r1.prediction.cam[:, :3]
                               + share.view(-1, 1) * r2.prediction.cam[:, :3])
    torch.testing.assert_close(preds.cam[0, 3:], r1.prediction.cam[0, 3:])  # q and -q: no change
    torch.testing.assert_close(preds.cam[:, 3:].norm(dim=-1), torch.ones(n))
    assert preds.weight.tolist() == [2.0, 4.0, 2.0] and bool(preds.done.all())
    with pytest.raises(ValueError, match="positive"):
        preds.blend(pos, r2, torch.tensor([1.0, 0.0, 1.0]))


def test_blend_keeps_the_heavier_rotation_where_the_windows_disagree():
    """Rotations more than BLEND_MAX_DEGREES apart are not averaged: the heavier one stands."""
    from vmr.adapt.adapt import BLEND_MAX_DEGREES

    n = 2
    preds = FramePredictions(torch.zeros(n, 5, 3), torch.zeros(n, 7), torch.zeros(n, 2), torch.zeros(n, 2, 4, 4),
                             torch.zeros(n, dtype=torch.bool), torch.zeros(n))
    pos = torch.arange(n)
    first = azimuth_quaternion(0.0).expand(n, 4)
    turned = azimuth_quaternion(BLEND_MAX_DEGREES + 30).expand(n, 4)

    def rec(q):
        return _fake_rec(torch.zeros(n, 5, 3), torch.cat((torch.ones(n, 3), q), 1), torch.zeros(n, 2),
                         torch.zeros(n, 2, 4, 4))

    preds.blend(pos, rec(first), torch.tensor([3.0, 1.0]))
    preds.blend(pos, rec(turned), torch.tensor([1.0, 3.0]))
    torch.testing.assert_close(preds.cam[0, 3:], first[0])  # the first window weighs more here
    torch.testing.assert_close(preds.cam[1, 3:], turned[1])  # and the second here
    near = azimuth_quaternion(BLEND_MAX_DEGREES - 10).expand(n, 4)
    preds.blend(pos, rec(near), torch.tensor([4.0, 4.0]))  # close enough to the current one: averaged
    assert not torch.allclose(preds.cam[0, 3:], first[0]) and not torch.allclose(preds.cam[0, 3:], near[0])


def test_blended_windows_weight_every_containing_window_and_resume_exactly(video, tmp_path):
    """blend_windows: each frame's weights sum to 1; frames that one window alone reports are that
    window's prediction; a run interrupted after window 0 resumes to the same result."""
    cfg = dataclasses.replace(SMALL, blend_windows=True)
    result = adapt(tiny_model(), video, cfg, tmp_path / "a", progress=False, write=False)
    # windows [0, 4) and [2, 6): window 1 reports 2..5 and shares 2, 3 with window 0
    torch.testing.assert_close(result.after.weight, torch.ones(6))
    last = adapt(tiny_model(), video, dataclasses.replace(SMALL, blend_windows=False), tmp_path / "b",
                 progress=False, write=False)  # fmt: skip
    for p in (0, 1, 4, 5):  # reported by one window alone: the same as the last-window report
        torch.testing.assert_close(result.after.verts[p], last.after.verts[p])
    assert not torch.allclose(result.after.verts[2:4], last.after.verts[2:4])

    def stop(window, iteration, logged):
        if (window, iteration) == (1, 0):
            raise KeyboardInterrupt

    with pytest.raises(AdaptInterrupted):
        adapt(tiny_model(), video, cfg, tmp_path / "c", progress=False, write=False, callback=stop)
    resumed = adapt(tiny_model(), video, cfg, tmp_path / "c", progress=False, write=False, resume=True)
    for name in FramePredictions.FIELDS:
        assert torch.equal(getattr(resumed.after, name), getattr(result.after, name)), name


def test_tuning_uses_the_sharpness_the_model_was_trained_at(video):
    """A model whose training ended at sigma x 0.25 (meta sigma_factor) is tuned at that sigma; an explicit
    AdaptConfig.objective.sigma wins; a model file without the field is tuned at the default sigma."""
    from vmr.model.objective import default_sigma, trained_sigma_factor

    items = [dict(video[i % len(video)], frame_index=i, id=f"{i:05d}") for i in range(4)]
    frames = VideoFrames.from_items(items)
    cfg = dataclasses.replace(SMALL, window_size=2, stride=1).resolved()
    plain, sharp = tiny_model(), tiny_model()
    sharp.meta = {"sigma_factor": 0.25}
    assert trained_sigma_factor(plain) == 1.0 and trained_sigma_factor(sharp) == 0.25
    size = frames.size
    assert _Run(plain, frames, cfg, None).objective.sigma == pytest.approx(default_sigma(size))
    assert _Run(sharp, frames, cfg, None).objective.sigma == pytest.approx(0.25 * default_sigma(size))
    fixed = dataclasses.replace(cfg, objective=ObjectiveConfig(sigma=1e-3))
    assert _Run(sharp, frames, fixed, None).objective.sigma == pytest.approx(1e-3)
    sharp.meta = {"sigma_factor": -1}
    with pytest.raises(ValueError, match="sigma_factor"):
        trained_sigma_factor(sharp)
