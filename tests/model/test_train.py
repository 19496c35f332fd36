"""The training chain on a tiny collection: ground truth never loaded, batches reproducible, resume exact,
K-means bases, both stages end to end, and the gloo DDP run equal to one process."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from vmr.errors import CheckpointError
from vmr.model import train as T
from vmr.model.losses import LossWeights
from vmr.model.objective import ObjectiveConfig


@pytest.fixture(scope="module")
def tiny_collection(tmp_path_factory):
    from vmr.data import CollectionConfig, write_collection

    out = tmp_path_factory.mktemp("birds")
    cfg = CollectionConfig(assets=["procedural/bird"], n=20, size=32, renderer="fast", background="solid",
                           split_fractions=(0.8, 0.2, 0.0), seed=3)  # fmt: skip
    write_collection(cfg, out, progress=False)
    return str(out)


def tiny_config(data: str, **kw) -> T.TrainConfig:
    base = dict(data=data, renderer="torch", objective=ObjectiveConfig(renderer="torch"), batch_size=4,
                uv_size=(32, 32), texels_per_side=2, template_subdivisions=1, num_bases=2, stage1_steps=3,
                stage2_steps=2, save_every=2, val_every=100, val_images=4, keypoint_map_images=8)  # fmt: skip
    base.update(kw)
    return T.TrainConfig(**base)


def test_training_reads_no_ground_truth(tiny_collection, monkeypatch):
    """The reader is opened with ground_truth=False and no batch carries a gt_ key."""
    from vmr.model import images as I

    seen = []
    real = I.RenderedCollection

    def spy(*args, **kwargs):
        seen.append(kwargs.get("ground_truth", True))
        return real(*args, **kwargs)

    monkeypatch.setattr(I, "RenderedCollection", spy)
    s = I.load_images(tiny_collection, "train", progress=False)
    assert seen and not any(seen)
    batch = s.batch(torch.arange(2))
    assert not [k for k in batch if k.startswith("gt_")]
    assert {f.name for f in dataclasses.fields(s)} == {"images", "masks", "keypoints", "has_keypoints", "ids",
                                                        "category", "keypoint_names", "flip", "groups"}  # fmt: skip
    assert s.groups is None  # identity labels only when asked for


def test_identity_labels_follow_the_images(tmp_path):
    """groups=True reads each image's asset name, in image order, through subsets and concatenation,
    still without ground truth; a collection's identities() works with ground_truth=False."""
    from vmr.data import CollectionConfig, RenderedCollection, write_collection
    from vmr.model.images import concatenate, load_images

    cfg = CollectionConfig(assets=["procedural/bird@1..2"], n=8, size=32, renderer="fast", background="solid",
                           split_fractions=(1.0, 0.0, 0.0), seed=5)  # fmt: skip
    write_collection(cfg, tmp_path, progress=False)
    truth = {s["id"]: s["asset"] for s in RenderedCollection(tmp_path, split="train").samples}
    assert set(truth.values()) == {"procedural/bird@1", "procedural/bird@2"}
    assert RenderedCollection(tmp_path, split="train", ground_truth=False).identities() == list(truth.values())
    s = load_images(tmp_path, "train", progress=False, groups=True)
    assert s.groups == [truth[i] for i in s.ids]
    sub = s.subset([3, 0])
    assert sub.groups == [s.groups[3], s.groups[0]]
    both = concatenate([s, sub])
    assert both.groups == s.groups + sub.groups
    assert concatenate([s, load_images(tmp_path, "train", progress=False)]).groups is None
    index = tmp_path / "index.json"
    data = json.loads(index.read_text())
    for sample in data["samples"]:
        del sample["asset"]
    index.write_text(json.dumps(data))
    assert load_images(tmp_path, "train", progress=False).groups is None  # no labels needed unless asked
    with pytest.raises(ValueError, match="no identity label"):
        load_images(tmp_path, "train", progress=False, groups=True)


def test_flip_mirrors_image_mask_and_keypoints(tiny_collection):
    from vmr.model.images import load_images

    s = load_images(tiny_collection, "train", progress=False)
    a = s.batch([0, 1], flip=[False, False])
    b = s.batch([0, 1], flip=[True, False])
    assert torch.equal(b["image"][0], a["image"][0].flip(-1))
    assert torch.equal(b["mask"][0], a["mask"][0].flip(-1))
    assert torch.equal(b["image"][1], a["image"][1])
    k = s.flip
    torch.testing.assert_close(b["keypoints"][0, :, 0], -a["keypoints"][0, k, 0])
    assert torch.equal(b["keypoints"][0, :, 2], a["keypoints"][0, k, 2])


def test_batch_plan_is_a_function_of_seed_stage_and_step():
    p1, p2 = T.BatchPlan(10, 4, 0, 0, 0.5), T.BatchPlan(10, 4, 0, 0, 0.5)
    for step in (5, 0, 3):
        i1, f1 = p1.indices(step)
        i2, f2 = p2.indices(step)
        assert torch.equal(i1, i2) and torch.equal(f1, f2)
    # each epoch visits every image once
    seen = torch.cat([p1.indices(s)[0] for s in range(5)])  # 20 positions = 2 epochs of 10
    assert sorted(seen[:10].tolist()) == list(range(10)) and sorted(seen[10:].tolist()) == list(range(10))
    assert not torch.equal(T.BatchPlan(10, 4, 1, 0, 0.5).indices(0)[0], p1.indices(0)[0])


def test_kmeans_bases_groups_shapes():
    g = torch.Generator().manual_seed(0)
    centres = torch.randn(3, 5, 3, generator=g) * 3
    shapes = centres.repeat_interleave(10, 0) + 0.01 * torch.randn(30, 5, 3, generator=g)
    bases = T.kmeans_bases(shapes, 3, seed=1)
    assert bases.shape == (3, 5, 3)
    d = torch.cdist(bases.reshape(3, -1), centres.reshape(3, -1))
    assert float(d.min(dim=1).values.max()) < 0.1


def test_group_means_average_each_label():
    g = torch.Generator().manual_seed(0)
    shapes = torch.randn(5, 4, 3, generator=g)
    means = T.group_means(shapes, ["b", "a", "b", "c", "a"])
    assert torch.allclose(means[0], (shapes[1] + shapes[4]) / 2)  # "a"
    assert torch.allclose(means[1], (shapes[0] + shapes[2]) / 2)  # "b"
    assert torch.allclose(means[2], shapes[3])
    with pytest.raises(ValueError, match="5 shapes but 2 group labels"):
        T.group_means(shapes, ["a", "b"])
    with pytest.raises(ValueError, match="bases_from='assets'"):
        T.TrainConfig(data="x", bases_from="assets")


def test_identity_bases_are_the_kmeans_of_identity_means(tmp_path):
    """bases_from="identities": stage 2's frozen bases are K-means of the stage-1 model's mean mesh per
    identity; with no more identities than bases, those means themselves."""
    from vmr.data import CollectionConfig, write_collection
    from vmr.model.images import load_images
    from vmr.model.io import load_model

    data = CollectionConfig(assets=["procedural/bird@1..2"], n=16, size=32, renderer="fast", background="solid",
                            split_fractions=(0.75, 0.25, 0.0), seed=4)  # fmt: skip
    write_collection(data, tmp_path / "data", progress=False)
    cfg = tiny_config(str(tmp_path / "data"), num_bases=4, bases_from="identities", stage2_steps=1)
    T.train(cfg, tmp_path / "run", progress=False)
    stage1 = load_model(tmp_path / "run" / "stage1.model.pt")
    images = load_images(cfg.data, "train", progress=False, groups=True)
    means = T.group_means(T.reconstruct_all(stage1, images, "cpu"), images.groups)
    bases = load_model(tmp_path / "run" / "stage2.model.pt").fixed_bases
    assert bases.shape == means.shape == (2, stage1.template_vertices.shape[0], 3)
    d = torch.cdist(bases.reshape(2, -1), means.reshape(2, -1))
    assert float(d.min(dim=1).values.max()) < 1e-2 * float(means.norm() / 2)


def test_phases_follow_the_paper():
    cfg = T.TrainConfig(data="x", stage1_steps=10, stage2_steps=8)
    p1 = T.stage_phases(cfg, "stage1")
    assert [(p.start, p.end) for p in p1] == [(0, 2), (2, 10)]
    assert p1[0].weights.camera > 0 and p1[1].weights.camera == 0
    p2 = T.stage_phases(cfg, "stage2")
    assert [(p.start, p.end) for p in p2] == [(0, 4), (4, 8)]  # warm-up : full = 1 : 1
    warm, full = p2
    assert not warm.flags.use_deform and warm.weights.arap == 0 and warm.weights.camera > 0
    assert full.flags.use_deform and full.weights.arap > 0 and full.weights.camera == 0 and full.keypoints == "map"
    ablation = T.stage_phases(dataclasses.replace(cfg, stage2_keypoints="vertices"), "stage2")
    assert [p.keypoints for p in ablation] == ["vertices", "vertices"]
    with pytest.raises(ValueError, match="stage2_keypoints"):
        T.TrainConfig(data="x", stage2_keypoints="nearest")


def test_stage2_lr_sets_the_network_rate_of_stage2_only():
    cfg = T.TrainConfig(data="x", lr=3e-4)
    assert T.stage_lr(cfg, "stage1") == T.stage_lr(cfg, "stage2") == 3e-4
    cfg = dataclasses.replace(cfg, stage2_lr=1e-4)
    assert T.stage_lr(cfg, "stage1") == 3e-4 and T.stage_lr(cfg, "stage2") == 1e-4
    with pytest.raises(ValueError, match="stage2_lr"):
        T.TrainConfig(data="x", stage2_lr=0.0)


def test_lr_steps_scale_the_network_rate_from_a_fraction_of_the_stage():
    cfg = T.TrainConfig(data="x", lr=3e-4, lr_steps=((0.8, 0.5), (0.9, 0.1)))
    rates = [T.scheduled_lr(cfg, "stage1", k, 10) for k in range(10)]
    assert rates == pytest.approx([3e-4] * 8 + [1.5e-4, 3e-5])
    assert T.scheduled_lr(T.TrainConfig(data="x"), "stage2", 9, 10) == T.TrainConfig().lr
    again = T.TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))  # lists in JSON -> pairs
    assert again == cfg and again.lr_steps == ((0.8, 0.5), (0.9, 0.1))
    for bad, word in [(((0.5, 0.1), (0.4, 0.1)), "above the one before"), (((1.0, 0.1),), r"in \(0, 1\)"),
                      (((0.5, 0.0),), "factor"), (((0.5,),), "pair"), ([[0.5, 0.1]], "tuple")]:
        with pytest.raises(ValueError, match=word):
            T.TrainConfig(data="x", lr_steps=bad)


def test_sigma_steps_sharpen_stage1_and_stage2_keeps_the_last_factor():
    cfg = T.TrainConfig(data="x", sigma_steps=((0.5, 0.5), (0.75, 0.25)))
    assert [T.scheduled_sigma(cfg, "stage1", k, 8) for k in range(8)] == [1.0] * 4 + [0.5] * 2 + [0.25] * 2
    assert T.scheduled_sigma(cfg, "stage2", 0, 8) == 0.25
    assert T.scheduled_sigma(T.TrainConfig(data="x"), "stage2", 0, 8) == 1.0
    again = T.TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    with pytest.raises(ValueError, match="sigma_steps: factor"):
        T.TrainConfig(data="x", sigma_steps=((0.5, -1.0),))


def test_objective_sharpened_scales_sigma_only():
    from tests.model.tiny import tiny_model
    from vmr.model.objective import Objective, ObjectiveConfig

    model = tiny_model()
    base = Objective(ObjectiveConfig(renderer="torch"), model, 32, "cpu")
    sharp = base.sharpened(0.25)
    assert sharp.sigma == pytest.approx(base.sigma * 0.25) and base.renderer.settings.sigma == base.sigma
    assert sharp.renderer.settings == base.renderer.settings.replace(sigma=sharp.sigma)
    with pytest.raises(ValueError, match="factor"):
        base.sharpened(0.0)


def test_lr_steps_flag_parses_pairs():
    import argparse

    from vmr.model.cli import add_train_arguments, train_config_from_args

    ap = argparse.ArgumentParser()
    add_train_arguments(ap)
    args = ap.parse_args(["--data", "d", "--out", "o", "--lr-steps", "0.8:0.333,0.95:0.1"])
    assert train_config_from_args(args).lr_steps == ((0.8, 0.333), (0.95, 0.1))
    with pytest.raises(SystemExit):
        ap.parse_args(["--data", "d", "--out", "o", "--lr-steps", "0.8"])


def test_lr_steps_apply_in_training_and_resume_exactly(tiny_collection, tmp_path):
    """The rate drops (and sigma sharpens) at the scheduled step (log.csv's lr, sigma), changes the result,
    and a run stopped
    exactly at the drop and resumed ends bit for bit where the uninterrupted run ends."""
    import csv

    from vmr.model.io import load_model

    cfg = tiny_config(tiny_collection, stage1_steps=4, stage2_steps=0, lr=1e-3, lr_steps=((0.5, 0.1),),
                      sigma_steps=((0.5, 0.25),))  # fmt: skip
    T.train(cfg, tmp_path / "full", stages=("stage1",), progress=False)
    with open(tmp_path / "full" / "log.csv") as f:
        rows = list(csv.DictReader(f))
    logged = {int(r["step"]): float(r["value"]) for r in rows if r["key"] == "lr"}
    assert logged[1] == pytest.approx(1e-3) and logged[4] == pytest.approx(1e-4)
    sigma = {int(r["step"]): float(r["value"]) for r in rows if r["key"] == "sigma"}
    assert sigma[4] == pytest.approx(0.25 * sigma[1])
    assert (tmp_path / "full" / "curves.png").stat().st_size > 0  # drawn at the validation of the last step
    T.train(dataclasses.replace(cfg, lr_steps=(), sigma_steps=()), tmp_path / "flat", stages=("stage1",), progress=False)

    def stop_at_drop(stage, step, logged):
        if step == 2 and not (tmp_path / "stopped").exists():
            (tmp_path / "stopped").touch()
            raise KeyboardInterrupt

    with pytest.raises(T.TrainingInterrupted):
        T.train(cfg, tmp_path / "resumed", stages=("stage1",), progress=False, callback=stop_at_drop)
    T.train(cfg, tmp_path / "resumed", stages=("stage1",), progress=False, resume=True)
    assert load_model(tmp_path / "full" / "stage1.model.pt").meta["sigma_factor"] == pytest.approx(0.25)
    assert load_model(tmp_path / "flat" / "stage1.model.pt").meta["sigma_factor"] == pytest.approx(1.0)
    ref, got, flat = (_params(load_model(tmp_path / d / "stage1.model.pt")) for d in ("full", "resumed", "flat"))
    assert all(torch.equal(ref[k], got[k]) for k in ref)
    assert any(not torch.equal(ref[k], flat[k]) for k in ref if ref[k].is_floating_point())


def _params(model):
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def test_chain_runs_end_to_end_and_resume_is_exact(tiny_collection, tmp_path):
    """Both stages run; a run interrupted (Ctrl-C) in each stage and resumed ends bit for bit where the
    uninterrupted run ends (torch backend: deterministic on the CPU)."""
    from vmr.model.io import load_model

    cfg = tiny_config(tiny_collection, stage2_steps=4)
    full = T.train(cfg, tmp_path / "full", progress=False)
    assert set(full["stages"]) == {"stage1", "stage2"}
    assert 0.0 <= full["stages"]["stage2"]["iou"] <= 1.0 and 0.0 <= full["stages"]["stage2"]["iou_hard"] <= 1.0
    ref = load_model(tmp_path / "full" / "stage2.model.pt")
    assert ref.keypoint_source == "map" and ref.fixed_bases.shape[0] <= 2
    assert ref.meta["category"] == "bird" and len(ref.meta["keypoint_names"]) == 14  # what evaluate checks

    stops = {("stage1", 2), ("stage2", 3)}

    def interrupt(stage, step, logged):
        if (stage, step) in stops:
            stops.discard((stage, step))
            raise KeyboardInterrupt

    out = tmp_path / "resumed"
    for _ in range(2):
        with pytest.raises(T.TrainingInterrupted) as info:
            T.train(cfg, out, progress=False, resume=True, callback=interrupt)
        assert info.value.path.exists()
    T.train(cfg, out, progress=False, resume=True, callback=interrupt)
    got = load_model(out / "stage2.model.pt")
    a, b = _params(ref), _params(got)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_resume_refuses_other_settings(tiny_collection, tmp_path):
    cfg = tiny_config(tiny_collection, stage1_steps=1, stage2_steps=0)
    T.train(cfg, tmp_path, stages=("stage1",), progress=False)
    with pytest.raises(CheckpointError, match="lr"):
        T.train(dataclasses.replace(cfg, lr=1e-3), tmp_path, stages=("stage1",), progress=False, resume=True)


def test_weights_switch_terms_off(tiny_collection, tmp_path):
    """A zero weight removes the term from the logged losses."""
    logged_keys = set()
    cfg = tiny_config(tiny_collection, stage1_steps=1, stage2_steps=0,
                      stage1_weights=LossWeights(arap=0.0, texture=0.0, flow_dt=0.0))  # fmt: skip
    T.train(cfg, tmp_path, stages=("stage1",), progress=False, callback=lambda s, k, log: logged_keys.update(log))
    assert "texture" not in logged_keys and "flow_dt" not in logged_keys and "mask" in logged_keys


def _ddp_worker(rank, world, cfg_dict, out, port, result):
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))  # fmt: skip
    torch.set_num_threads(1)
    cfg = T.TrainConfig.from_dict(cfg_dict)
    T.train(cfg, out, stages=("stage1",), progress=False)
    torch.distributed.destroy_process_group()


def test_gloo_ddp_matches_one_process(tiny_collection, tmp_path):
    """2 CPU processes (gloo) with the same global batch take the step of 1 process (GroupNorm model):
    after one step Adam's first moment is 0.1 x the gradient, which must be the one-process gradient
    of the whole batch to float32 rounding. (Parameters are not compared: Adam's first step moves each
    one by about lr whatever its gradient's size, so float noise on near-zero gradients flips signs.)"""
    import socket

    import torch.multiprocessing as mp

    cfg = tiny_config(tiny_collection, stage1_steps=1, stage2_steps=0, flip_prob=0.5)
    T.train(cfg, tmp_path / "one", stages=("stage1",), progress=False)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, cfg.to_dict(), str(tmp_path / "two"), port, None), nprocs=2, join=True)
    one = torch.load(tmp_path / "one" / "stage1.ckpt.pt")
    two = torch.load(tmp_path / "two" / "stage1.ckpt.pt")
    assert one["step"] == two["step"] == 1
    m1 = [st["exp_avg"] for st in one["optimizer"]["state"].values()]
    m2 = [st["exp_avg"] for st in two["optimizer"]["state"].values()]
    assert len(m1) == len(m2) > 0
    assert max(float(a.abs().max()) for a in m1) > 0
    for a, b in zip(m1, m2):
        scale = float(a.abs().max())
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4 * scale + 1e-12)


def test_stage2_starts_from_a_named_model_file(tiny_collection, tmp_path):
    """init_model: a stage-1 model file gives the stage 2 the chain gives from its own stage-1 file; a
    stage-2 model file keeps its bases; wrong stages, a missing file or other network settings fail."""
    from vmr.model.io import load_model

    cfg = tiny_config(tiny_collection, stage2_steps=2)
    T.train(cfg, tmp_path / "chain", progress=False)
    s1 = tmp_path / "chain" / "stage1.model.pt"
    # the chain's own stage 2 from its stage-1 file (not the in-memory stage-1 model)
    T.train(cfg, tmp_path / "fromfile", stages=("stage1",), progress=False)
    T.train(cfg, tmp_path / "fromfile", stages=("stage2",), progress=False)
    named = dataclasses.replace(cfg, init_model=str(s1))
    T.train(named, tmp_path / "named", stages=("stage2",), progress=False)
    a = _params(load_model(tmp_path / "fromfile" / "stage2.model.pt"))
    b = _params(load_model(tmp_path / "named" / "stage2.model.pt"))
    for k in a:
        assert torch.equal(a[k], b[k]), k

    s2 = tmp_path / "named" / "stage2.model.pt"
    again = dataclasses.replace(cfg, init_model=str(s2))
    T.train(again, tmp_path / "again", stages=("stage2",), progress=False)
    before, after = load_model(s2), load_model(tmp_path / "again" / "stage2.model.pt")
    assert torch.equal(before.fixed_bases, after.fixed_bases)
    assert any(not torch.equal(v, after.state_dict()[k]) for k, v in before.state_dict().items()
               if v.is_floating_point())  # fmt: skip

    with pytest.raises(ValueError, match="--stages stage2"):
        T.train(named, tmp_path / "bad", progress=False)
    with pytest.raises(FileNotFoundError, match="no such model file"):
        T.train(dataclasses.replace(cfg, init_model=str(tmp_path / "none.pt")), tmp_path / "bad",
                stages=("stage2",), progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="texels_per_side"):
        T.train(dataclasses.replace(named, texels_per_side=3), tmp_path / "bad", stages=("stage2",),
                progress=False)  # fmt: skip


@pytest.mark.parametrize("kw, stages, error", [
    ({"uv_size": (30, 64)}, None, "multiples of 32"),
    ({}, ("stage2",), "run stage 1 first"),
])  # fmt: skip
def test_bad_settings_fail_before_anything_is_written(tiny_collection, tmp_path, kw, stages, error):
    with pytest.raises((ValueError, FileNotFoundError), match=error):
        T.train(tiny_config(tiny_collection, **kw), tmp_path / "out", stages=stages, progress=False)
    assert not (tmp_path / "out").exists()


def test_restart_from_exported_weights_continues_with_a_fresh_adam(tiny_collection, tmp_path):
    """A run whose checkpoint is lost continues from its exported fp16 weights: from the step they reached,
    the rate ramped up after a fresh Adam (log.csv), the result close to (not equal to) the uninterrupted
    run's, and its own chunks resume bit for bit; wrong stage, a checkpoint in OUT, other settings and
    --resume are refused."""
    import csv

    from vmr.model.io import export_weights, load_model

    cfg = tiny_config(tiny_collection, stage1_steps=6, stage2_steps=0, lr=1e-3)

    def stop_at(n):
        def cb(stage, step, logged):
            if step == n:
                raise KeyboardInterrupt
        return cb

    with pytest.raises(T.TrainingInterrupted):
        T.train(cfg, tmp_path / "lost", stages=("stage1",), progress=False, callback=stop_at(2))
    weights = export_weights(tmp_path / "lost" / "stage1.ckpt.pt", tmp_path / "w.pt")
    assert load_model(weights).meta["step"] == 2 and load_model(weights).meta["stage"] == "stage1"

    summary = T.train(cfg, tmp_path / "restarted", stages=("stage1",), progress=False, restart_from=weights,
                      restart_ramp=2)  # fmt: skip
    assert summary["restart"] == {"from": str(weights), "step": 2, "ramp": 2}
    with open(tmp_path / "restarted" / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert min(int(r["step"]) for r in rows if r["key"] == "total") > 2  # no step before the restart's is run
    # the rate of the update from step 2 is half the rate, from step 3 on the full rate
    rates = {int(r["step"]): float(r["value"]) for r in rows if r["key"] == "lr"}
    assert rates[6] == pytest.approx(1e-3)
    assert T.restart_factor({"step": 2, "ramp": 2}, 2) == 0.5 and T.restart_factor({"step": 2, "ramp": 2}, 3) == 1.0
    assert T.restart_factor(None, 0) == 1.0 and T.restart_factor({"step": 2, "ramp": 2}, 1) == 1.0

    # the restarted run's own checkpoints carry the restart: stopped and resumed, it ends where it ends
    with pytest.raises(T.TrainingInterrupted):
        T.train(cfg, tmp_path / "chunks", stages=("stage1",), progress=False, restart_from=weights, restart_ramp=2,
                callback=stop_at(3))  # fmt: skip
    T.train(cfg, tmp_path / "chunks", stages=("stage1",), progress=False, resume=True)
    T.train(cfg, tmp_path / "full", stages=("stage1",), progress=False)
    a, b, full = (_params(load_model(tmp_path / d / "stage1.model.pt")) for d in ("restarted", "chunks", "full"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], full[k]) for k in a if a[k].is_floating_point())

    with pytest.raises(ValueError, match="--resume"):
        T.train(cfg, tmp_path / "restarted", stages=("stage1",), progress=False, restart_from=weights)
    with pytest.raises(ValueError, match="starts with stage2"):
        T.train(cfg, tmp_path / "s2", stages=("stage2",), progress=False, restart_from=weights)
    with pytest.raises(ValueError, match="texels_per_side"):
        T.train(dataclasses.replace(cfg, texels_per_side=3), tmp_path / "bad", stages=("stage1",), progress=False,
                restart_from=weights)  # fmt: skip
    with pytest.raises(ValueError, match="past the run's 1 stage1 steps"):
        T.train(dataclasses.replace(cfg, stage1_steps=1), tmp_path / "bad", stages=("stage1",), progress=False,
                restart_from=weights)  # fmt: skip
    with pytest.raises(ValueError, match="not with --resume"):
        T.train(cfg, tmp_path / "bad", stages=("stage1",), progress=False, restart_from=weights, resume=True)
    with pytest.raises(FileNotFoundError, match="no such model file"):
        T.train(cfg, tmp_path / "bad", stages=("stage1",), progress=False, restart_from=tmp_path / "none.pt")
    assert not (tmp_path / "bad").exists()
