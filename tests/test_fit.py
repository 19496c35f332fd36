"""``vmr fit``: outputs, resume, Ctrl-C, and the same run on every backend ending at the same mesh."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

import renderers
from vmr.checkpoint import load_checkpoint
from vmr.cli import main
from vmr.errors import CheckpointError
from vmr.fit import FitConfig, FitInterrupted, fit

SHORT = dict(views=4, steps=25, image_size=48, eval_size=64, frames=5, save_every=10)
TINY = ["--renderer", "torch", "--views", "2", "--image-size", "16", "--quiet"]  # a CLI fit of a few seconds


@pytest.fixture(scope="module")
def torch_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit_torch")
    return out, fit(FitConfig(renderer="torch", **SHORT), out, progress=False)


def _copy(run, tmp_path):
    out, _ = run
    dst = tmp_path / "copy"
    shutil.copytree(out, dst)
    return dst


def test_outputs_and_progress(torch_run):
    out, summary = torch_run
    assert sorted(os.listdir(out)) == sorted(summary["files"].values())  # every file written is listed, no more
    for name in summary["files"].values():
        assert (out / name).stat().st_size > 0, name
    assert {"mesh.obj", "vertices.npy", "fit.gif", "loss.png", "summary.json", "checkpoint.pt"} <= set(os.listdir(out))
    saved = json.loads((out / "summary.json").read_text())
    assert saved["iou"] == summary["iou"] and saved["files"] == summary["files"]
    first, last = summary["config"], summary["final_loss"]
    assert first["steps"] == 25 and last["step"] == 24
    import trimesh

    mesh = trimesh.load(out / "mesh.obj", process=False)
    assert len(mesh.vertices) == 642 and mesh.visual.vertex_colors.shape == (642, 4)
    assert summary["iou"] > 0.6  # a short run already moves the sphere toward the target


def test_gif_has_frame_delays_and_row_labels(torch_run):
    from PIL import Image, ImageSequence

    out, _ = torch_run
    gif = Image.open(out / "fit.gif")
    frames = list(ImageSequence.Iterator(gif))
    assert len(frames) == 6  # every 25 // 5 = 5 steps, and the last
    assert all(f.info["duration"] == 100 for f in frames)
    size = SHORT["image_size"]
    assert gif.size == (48 + 3 * size, 2 * size + 14)  # label margin + 3 views, two rows + caption
    first = np.asarray(frames[0].convert("L"))
    for row in range(2):  # "target" over "fit": dark text in the white margin of both rows
        margin = first[row * size:(row + 1) * size, :48]
        assert margin.min() < 100 and np.median(margin) > 200, row
    assert first[2 * size:, 48:].min() < 100  # "step s / S" caption


def test_cli_lists_exactly_the_files_written(capsys, tmp_path):
    out = tmp_path / "run"
    assert main(["fit", *TINY, "--steps", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert printed.startswith(f"outputs in {out}: ")
    listed = printed.split(": ", 1)[1].split(", ")
    summary = json.loads((out / "summary.json").read_text())
    assert listed == list(summary["files"].values())
    assert sorted(listed) == sorted(os.listdir(out))


def test_resume_of_a_finished_run_runs_no_step(torch_run, tmp_path):
    out = _copy(torch_run, tmp_path)
    resumed = fit(FitConfig(renderer="torch", **SHORT), out, resume=True, progress=False)
    assert resumed["steps_run"] == 0
    assert resumed["iou"] == pytest.approx(torch_run[1]["iou"])


def test_resume_with_more_steps_extends(torch_run, tmp_path):
    out = _copy(torch_run, tmp_path)
    notes = []
    got = fit(FitConfig(renderer="torch", **{**SHORT, "steps": 30}), out, resume=True, progress=False,
              log=notes.append)  # fmt: skip
    assert got["steps_run"] == 5 and got["final_loss"]["step"] == 29
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 30
    assert any("at step 25 of 30" in n for n in notes)


def test_resume_refuses_other_settings_naming_each(torch_run, tmp_path):
    out = _copy(torch_run, tmp_path)
    with pytest.raises(CheckpointError) as info:
        fit(FitConfig(renderer="torch", **{**SHORT, "views": 3, "w_edge": 0.25}), out, resume=True, progress=False)
    msg = str(info.value)
    assert "views: checkpoint 4, now 3" in msg and "w_edge: checkpoint 0.5, now 0.25" in msg
    assert "steps" in msg  # says which setting may change
    with pytest.raises(CheckpointError, match="beyond steps=20"):
        fit(FitConfig(renderer="torch", **{**SHORT, "steps": 20}), out, resume=True, progress=False)


def test_resume_without_checkpoint_says_so_and_starts_fresh(capsys, tmp_path):
    assert main(["fit", *TINY, "--steps", "2", "--out", str(tmp_path), "--resume"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"resume: no checkpoint at {tmp_path / 'checkpoint.pt'}; starting at step 0"]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 2


def test_interrupt_saves_a_checkpoint_that_resumes_to_the_same_mesh(torch_run, tmp_path):
    def stop_at_12(step, record):
        if step == 12:
            raise KeyboardInterrupt

    with pytest.raises(FitInterrupted) as info:
        fit(FitConfig(renderer="torch", **SHORT), tmp_path, progress=False, callback=stop_at_12)
    assert info.value.step == 12 and info.value.checkpoint == tmp_path / "checkpoint.pt"
    assert str(tmp_path / "checkpoint.pt") in str(info.value)
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck["step"] == 12 and len(ck["history"]) == 12  # the interrupt came after step 12, not the save at 10
    assert sorted(os.listdir(tmp_path)) == ["checkpoint.pt"]  # no temporary file left
    got = fit(FitConfig(renderer="torch", **SHORT), tmp_path, resume=True, progress=False)
    assert got["steps_run"] == 13
    ref = np.load(torch_run[0] / "vertices.npy")
    np.testing.assert_allclose(np.load(tmp_path / "vertices.npy"), ref, atol=1e-5)


def _interrupted_in_call(n: int):
    """A train_step that raises KeyboardInterrupt inside its n-th call (before any update)."""
    import vmr.fit

    real, calls = vmr.fit.train_step, []

    def step(problem, state, cfg):
        calls.append(state.step)
        if len(calls) == n:
            raise KeyboardInterrupt
        return real(problem, state, cfg)

    return step


def test_interrupt_inside_a_step_keeps_the_last_whole_checkpoint(monkeypatch, tmp_path):
    import vmr.fit

    monkeypatch.setattr(vmr.fit, "train_step", _interrupted_in_call(13))  # 12 steps done, the last save at 10
    with pytest.raises(FitInterrupted, match="last checkpoint") as info:
        fit(FitConfig(renderer="torch", **SHORT), tmp_path / "a", progress=False)
    assert info.value.step == 12 and load_checkpoint(tmp_path / "a" / "checkpoint.pt")["step"] == 10
    monkeypatch.setattr(vmr.fit, "train_step", _interrupted_in_call(3))  # before the first save
    with pytest.raises(FitInterrupted, match="no checkpoint saved") as info:
        fit(FitConfig(renderer="torch", **SHORT), tmp_path / "b", progress=False)
    assert info.value.checkpoint is None and not (tmp_path / "b").exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_in_the_cli(tmp_path, signum):
    """SIGINT (Ctrl-C) or SIGTERM (`kill`, a batch scheduler) to a running `vmr fit`: exit 128 + the
    signal's number (130, 143), one line with the checkpoint and the command that resumes."""
    out = tmp_path / "run"
    argv = ["fit", *TINY, "--steps", "100000", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "vmr", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 300
        while not (out / "checkpoint.pt").exists():  # written every 50 steps: the loop is running
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else ""
            time.sleep(0.2)
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signum, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("vmr fit: interrupted at step ")
    assert f"checkpoint saved to {out / 'checkpoint.pt'}" in lines[0]
    assert lines[0].endswith("resume with: vmr " + " ".join(argv) + " --resume")
    assert load_checkpoint(out / "checkpoint.pt")["step"] >= 50


@pytest.mark.parametrize("name", [n for n in renderers.known() if n != "torch"])
def test_other_backends_end_at_the_same_mesh(torch_run, tmp_path, name):
    if renderers.available()[name] != "available":
        pytest.skip(f"{name} {renderers.available()[name]}")
    out, ref = torch_run
    got = fit(FitConfig(renderer=name, **SHORT), tmp_path, progress=False)
    assert abs(got["iou"] - ref["iou"]) < 0.01
    va, vb = np.load(out / "vertices.npy"), np.load(tmp_path / "vertices.npy")
    size = np.linalg.norm(va.max(0) - va.min(0))
    assert np.linalg.norm(va - vb, axis=1).mean() < 0.01 * size


def test_auto_renderer_is_resolved_and_announced(tmp_path):
    from renderers.auto import fastest

    notes = []
    got = fit(FitConfig(views=2, steps=1, image_size=16, eval_size=16, subdivisions=1), tmp_path, progress=False,
              log=notes.append)  # fmt: skip
    assert got["config"]["renderer"] == fastest("cpu")
    assert notes == [f"renderer: {fastest('cpu')} (auto: the fastest available on cpu)"]


def test_cli_render_and_gradcheck(tmp_path, capsys):
    png = tmp_path / "x.png"
    assert main(["render", "--image-size", "32", "--out", str(png), _default_mesh(tmp_path)]) == 0
    from PIL import Image

    assert Image.open(png).size == (32, 32)
    assert main(["gradcheck", "--renderers", "torch", "--modes", "softmax-prod-vertex", "--image-size", "12"]) == 0
    assert capsys.readouterr().out.strip().endswith("all agree")
    assert main(["info"]) == 0
    info = capsys.readouterr().out
    assert "cuda: False" not in info
    working = "cpu,cuda" if torch.cuda.is_available() else "cpu"
    assert f"torch  available  devices: {working}" in info


def _default_mesh(tmp_path):
    from vmr.io import write_obj
    from vmr.shapes import default_target

    v, f, c = default_target(2)
    path = tmp_path / "t.obj"
    write_obj(path, v, f, c)
    return str(path)
