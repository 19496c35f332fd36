"""``vmr adapt-many``: 2 tiny rendered videos (procedural bird, 3 frames, 64 px) with a tiny untrained model,
1 iteration, windows of 2, on the process pool (through the command line, with a third video whose masks
folder is missing) and on Ray (a local 2-CPU cluster, 1 CPU a video; skipped without ray); a finished
video is skipped; an interrupted video resumes from its last finished window; the list's format errors;
--ray without ray."""

import json

import pytest

from tests.model.tiny import run_vmr, write_tiny_model
from vmr.adapt.many import (
    DONE,
    SUMMARY_JSON,
    SUMMARY_MD,
    ManySettings,
    add_adapt_many_command,
    missing_inputs,
    read_video_list,
    run_many,
    run_video,
)
from vmr.adapt.windows import sliding_windows

FRAMES, WINDOW, STRIDE = 3, 2, 1
ADAPT = ["--renderer", "torch", "--window", WINDOW, "--stride", STRIDE, "--iterations", 1, "--batch-size", 2,
         "--display-size", 32, "--camera-hypotheses", 1]  # fmt: skip


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from vmr.data.video import VideoConfig, write_video

    root = tmp_path_factory.mktemp("many")
    for k in (1, 2):
        cfg = VideoConfig(asset="procedural/bird", frames=FRAMES, seed=k, size=64, background="solid", renderer="fast")
        write_video(cfg, root / f"bird{k}", progress=False, mp4=False)
    (root / "videos.txt").write_text("# two rendered videos (their own masks) and one with a missing masks folder\n"
                                     "bird1\n"
                                     "bird2 - second   # named\n"
                                     "bird1/frames no_such_masks broken\n")  # fmt: skip
    return {"root": root, "model": write_tiny_model(root / "tiny.pt")}


@pytest.fixture(scope="module")
def pool_run(inputs):
    """``vmr --threads 1 adapt-many --videos videos.txt --workers 2 ...`` (then the list's 3 rows)."""
    out = inputs["root"] / "pool"
    argv = ["adapt-many", "--videos", inputs["root"] / "videos.txt", "--out", out, "--checkpoint", inputs["model"],
            "--workers", 2, *ADAPT, "--quiet"]  # fmt: skip
    with pytest.MonkeyPatch.context() as mp, pytest.warns(UserWarning, match="1 of 3 videos .* broken: no masks"):
        rc = run_vmr(argv, add_adapt_many_command, mp)
    return {"rc": rc, "out": out, "summary": json.loads((out / SUMMARY_JSON).read_text())}


def test_pool_adapts_each_video_and_reports_the_failing_one(pool_run):
    out, rows = pool_run["out"], pool_run["summary"]["videos"]
    assert pool_run["rc"] == 1  # one video failed
    assert [r["name"] for r in rows] == ["bird1", "second", "broken"]
    assert [r["status"] for r in rows] == ["done", "done", "failed"]
    assert pool_run["summary"]["counts"] == {"done": 2, "skipped": 0, "failed": 1}
    broken = rows[2]
    assert broken["error"].startswith("FileNotFoundError: ") and "no_such_masks" in broken["error"]
    assert not (out / "broken" / DONE).exists()
    windows = len(sliding_windows(FRAMES, WINDOW, STRIDE))
    for row in rows[:2]:
        folder = out / row["name"]
        assert row["frames"] == FRAMES and row["windows"] == windows and row["seconds"] > 0
        metrics = json.loads((folder / "metrics.json").read_text())
        assert [w["iterations"] for w in metrics["windows"]] == [1] * windows
        assert row["J_before"] == pytest.approx(metrics["video"]["before"]["J"])
        assert row["J_after"] == pytest.approx(metrics["video"]["after"]["J"])
        done = json.loads((folder / DONE).read_text())
        assert done["status"] == "done" and done["metrics"]["J"]["after"] == row["J_after"]
        assert (folder / "animation.glb").is_file() and (folder / "adapt.ckpt.pt").is_file()
    md = (out / SUMMARY_MD).read_text()
    for row in rows:
        assert f"| {row['name']} |" in md and f"| {row['status']} |" in md
    assert "no_such_masks" in md


def test_a_finished_video_is_skipped(pool_run, inputs, capsys):
    out = pool_run["out"]
    stamps = {n: (out / n / DONE).stat().st_mtime_ns for n in ("bird1", "second")}
    jobs = [j for j in read_video_list(str(inputs["root"] / "videos.txt")) if j.name != "broken"]
    settings = ManySettings(str(inputs["model"]), 64, _config(), threads=1)
    rows = run_many(jobs, settings, out, workers=2)
    assert "2 already done, 0 to adapt" in capsys.readouterr().out
    assert [r["status"] for r in rows] == ["skipped", "skipped"]
    before = {r["name"]: r for r in pool_run["summary"]["videos"]}
    for r in rows:
        assert (r["frames"], r["J_after"]) == (before[r["name"]]["frames"], before[r["name"]]["J_after"])
    assert {n: (out / n / DONE).stat().st_mtime_ns for n in stamps} == stamps
    assert json.loads((out / SUMMARY_JSON).read_text())["counts"] == {"done": 0, "skipped": 2, "failed": 0}


def test_an_interrupted_video_resumes_from_its_last_finished_window(pool_run, inputs, tmp_path):
    from vmr.adapt.adapt import AdaptInterrupted, adapt
    from vmr.adapt.cli import open_video
    from vmr.model.predict import load_predictor_model

    job = next(j for j in read_video_list(str(inputs["root"] / "videos.txt")) if j.name == "bird1")
    settings = ManySettings(str(inputs["model"]), 64, _config(), threads=1)
    items, names, gt = open_video(job.video, job.masks, settings.image_size)

    def stop_in_window_1(window, iteration, logged):
        if window == 1:
            raise KeyboardInterrupt

    with pytest.raises(AdaptInterrupted):
        adapt(load_predictor_model(settings.model), items, settings.config, tmp_path / "bird1", progress=False,
              names=names, gt_masks=gt, callback=stop_in_window_1)  # fmt: skip
    first = json.loads(json.dumps(_checkpoint_log(tmp_path / "bird1")))
    assert len(first) == 1  # window 0 finished, window 1 did not
    row = run_video(job, settings, str(tmp_path))
    assert row["status"] == "done", row["error"]
    log = json.loads((tmp_path / "bird1" / "metrics.json").read_text())["windows"]
    assert len(log) == row["windows"] and log[0] == first[0]  # window 0's log (its timing too) was not redone
    # every batch is a function of (seed, window, iteration): resumed, it ends as the uninterrupted pool run did
    pool = next(r for r in pool_run["summary"]["videos"] if r["name"] == "bird1")
    assert row["J_after"] == pytest.approx(pool["J_after"], abs=1e-6)


def _checkpoint_log(folder):
    from vmr.adapt.adapt import CHECKPOINT
    from vmr.checkpoint import load_checkpoint

    return load_checkpoint(folder / CHECKPOINT)["log"]


def test_ray_adapts_both_videos_as_the_pool_does(pool_run, inputs):
    pytest.importorskip("ray", reason="ray is not installed (the optional extra: pip install -e '.[ray]')")
    jobs = [j for j in read_video_list(str(inputs["root"] / "videos.txt")) if j.name != "broken"]
    settings = ManySettings(str(inputs["model"]), 64, _config(), threads=1)
    out = inputs["root"] / "ray"
    rows = run_many(jobs, settings, out, ray=True, progress=False,
                    ray_init={"num_cpus": 2, "include_dashboard": False, "log_to_driver": False})  # fmt: skip
    assert [r["status"] for r in rows] == ["done", "done"], [r["error"] for r in rows]
    pool = {r["name"]: r for r in pool_run["summary"]["videos"]}
    for r in rows:
        assert (out / r["name"] / DONE).is_file()
        assert (r["frames"], r["windows"]) == (pool[r["name"]]["frames"], pool[r["name"]]["windows"])
        # same model, frames, seed and one thread: the same adaptation wherever it ran
        assert r["J_before"] == pytest.approx(pool[r["name"]]["J_before"], abs=1e-6)
        assert r["J_after"] == pytest.approx(pool[r["name"]]["J_after"], abs=1e-6)


def _config():
    """The :class:`AdaptConfig` of ``ADAPT`` (as the command line builds it)."""
    import argparse

    from vmr.adapt.cli import config_from_args

    sub = argparse.ArgumentParser().add_subparsers()
    parser = add_adapt_many_command(sub)
    args = parser.parse_args(["--videos", "x", "--out", "x", "--checkpoint", "x", *map(str, ADAPT)])
    return config_from_args(args)


def test_list_entries_and_their_errors(tmp_path):
    (tmp_path / "a.txt").write_text("v1.mp4 m1\n\n'my video' - named  # a comment\n")
    jobs = read_video_list(str(tmp_path / "a.txt"))
    assert [(j.name, j.masks is None) for j in jobs] == [("v1", False), ("named", True)]
    assert jobs[0].video == str(tmp_path / "v1.mp4") and jobs[0].masks == str(tmp_path / "m1")
    assert [j.name for j in read_video_list("x/bear,y/cat.mp4 m c2")] == ["bear", "c2"]
    with pytest.raises(ValueError, match="also"):
        read_video_list("x/bear,y/bear")
    with pytest.raises(ValueError, match="4 fields"):
        read_video_list("a b c d")
    with pytest.raises(ValueError, match="no video"):
        read_video_list(" , ")
    with pytest.raises(FileNotFoundError, match="no such list file"):
        read_video_list(str(tmp_path / "missing.txt"))
    with pytest.raises(ValueError, match="name '../up'"):
        read_video_list("v ../m ../up")


def test_ray_missing_is_one_line_naming_the_extra(inputs, monkeypatch, capsys, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # "import ray" raises ImportError
    argv = ["adapt-many", "--videos", inputs["root"] / "videos.txt", "--out", tmp_path / "out", "--checkpoint",
            inputs["model"], "--ray", *ADAPT]  # fmt: skip
    assert run_vmr(argv, add_adapt_many_command, monkeypatch) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vmr adapt-many: error: --ray needs Ray") and ".[ray]" in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_missing_paths_are_named_before_any_video_runs(inputs, tmp_path, monkeypatch):
    """A missing video or masks folder is one warning up front (the batch still runs the others)."""
    from vmr.adapt import many

    root = inputs["root"]
    jobs = read_video_list(f"{root / 'bird1'},{root / 'no_such_video.mp4'},{root / 'bird2'} {root / 'nope'} b2")
    assert missing_inputs(jobs) == [f"no_such_video: no video {root / 'no_such_video.mp4'}",
                                    f"b2: no masks {root / 'nope'}"]  # fmt: skip
    def pool(pending, settings, out, workers, on_row):  # no adaptation: every video a failed row
        for job in pending:
            on_row(many.failed_record(job, RuntimeError("not run in this test")))

    monkeypatch.setattr(many, "run_pool", pool)
    settings = ManySettings(model=str(inputs["model"]), image_size=64, config=None, threads=1)
    with pytest.warns(UserWarning, match=r"2 of 3 videos to adapt will fail: no_such_video: no video .*; b2: no masks"):
        rows = run_many(jobs, settings, tmp_path / "out", progress=False)
    assert [r["name"] for r in rows] == ["bird1", "no_such_video", "b2"]  # all three still went to the pool
