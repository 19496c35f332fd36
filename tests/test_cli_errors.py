"""Every ordinary mistake on the command line: one line naming the argument or file, exit 2, no traceback
(unless --debug / VMR_DEBUG=1), and no empty output folder left behind."""

import os

import numpy as np
import pytest

from vmr.cli import _resume_hint, main


def run(capsys, *argv):
    """(exit code, stdout, stderr) of ``vmr argv...`` in this process."""
    try:
        rc = main(list(argv))
    except SystemExit as exc:  # argparse's usage errors exit from parse_args
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *names):
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "error:" in lines[0] and "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    rng = np.random.default_rng(0)
    junk = bytes(rng.integers(0, 256, 4000, dtype=np.uint8))
    paths = {}
    for ext in ("obj", "glb", "ply"):
        paths[f"corrupt.{ext}"] = d / f"corrupt.{ext}"
        paths[f"corrupt.{ext}"].write_bytes(junk)
    paths["empty.obj"] = d / "empty.obj"
    paths["empty.obj"].write_text("")
    paths["vertices-only.obj"] = d / "vertices-only.obj"
    paths["vertices-only.obj"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    paths["good.obj"] = d / "good.obj"
    paths["good.obj"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return paths


def test_missing_mesh_file(capsys, tmp_path):
    missing = tmp_path / "nothere.obj"
    rc, _, err = run(capsys, "render", str(missing), "--out", str(tmp_path / "x.png"))
    assert_one_line_error(rc, err, str(missing), "does not exist")


def test_missing_fit_target(capsys, tmp_path):
    missing = tmp_path / "nothere.ply"
    rc, _, err = run(capsys, "fit", "--target", str(missing), "--out", str(tmp_path / "out"), "--quiet")
    assert_one_line_error(rc, err, str(missing))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["render", "fit"])
def test_unknown_renderer(capsys, tmp_path, files, command):
    args = [str(files["good.obj"])] if command == "render" else ["--steps", "1", "--quiet"]
    rc, _, err = run(capsys, command, *args, "--renderer", "nope", "--out", str(tmp_path / "o" / "x.png"))
    line = assert_one_line_error(rc, err, "'nope'", "available")
    assert line.startswith(f"vmr {command}: error:")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["0", "-3", "abc", "4,", "1,2,3", ""])
def test_bad_image_size(capsys, tmp_path, files, value):
    rc, _, err = run(capsys, "render", str(files["good.obj"]), "--image-size", value)
    line = assert_one_line_error(rc, err, "--image-size", repr(value))
    assert "_image_size" not in line and "invalid" not in line


@pytest.mark.parametrize("option", ["--steps", "--views", "--image-size"])
@pytest.mark.parametrize("value", ["0", "x"])
def test_fit_counts_must_be_positive(capsys, option, value):
    rc, _, err = run(capsys, "fit", option, value)
    assert_one_line_error(rc, err, option, "positive integer", repr(value))


def test_threads_must_be_positive(capsys):
    rc, _, err = run(capsys, "--threads", "0", "info")
    assert_one_line_error(rc, err, "--threads")


@pytest.mark.parametrize("name", ["corrupt.obj", "corrupt.glb", "corrupt.ply"])
@pytest.mark.parametrize("command", ["render", "fit"])
def test_corrupt_mesh_names_the_file(capsys, tmp_path, files, name, command):
    path = str(files[name])
    if command == "render":
        rc, _, err = run(capsys, "render", path, "--out", str(tmp_path / "new" / "x.png"))
    else:
        rc, _, err = run(capsys, "fit", "--target", path, "--out", str(tmp_path / "new"), "--quiet")
    line = assert_one_line_error(rc, err, path)
    assert "charset_normalizer" not in line
    assert ("not a text" in line) if name.endswith(".obj") else ("cannot be parsed" in line)
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("name", ["empty.obj", "vertices-only.obj"])
def test_mesh_without_faces(capsys, files, name):
    rc, _, err = run(capsys, "render", str(files[name]))
    assert_one_line_error(rc, err, str(files[name]), "no faces")


def test_mesh_of_unknown_format(capsys, tmp_path):
    path = tmp_path / "mesh.abc"
    path.write_text("v 0 0 0\n")
    rc, _, err = run(capsys, "render", str(path))
    assert_one_line_error(rc, err, str(path), "unknown mesh format", "'.abc'")


def test_debug_flag_and_env_keep_the_traceback(capsys, monkeypatch, tmp_path):
    missing = str(tmp_path / "nothere.obj")
    rc, _, err = run(capsys, "--debug", "render", missing)
    assert rc == 2 and "Traceback" in err and err.strip().splitlines()[-1].startswith("vmr render: error:")
    monkeypatch.setenv("VMR_DEBUG", "1")
    rc, _, err = run(capsys, "render", missing)
    assert rc == 2 and "Traceback" in err
    monkeypatch.setenv("VMR_DEBUG", "0")
    rc, _, err = run(capsys, "render", missing)
    assert_one_line_error(rc, err, missing)


def test_failure_after_the_folder_was_made_removes_it(capsys, tmp_path, files):
    """PIL refuses the file name only after `vmr render` created its folder: the folder goes again."""
    out = tmp_path / "a" / "b" / "image.nosuchformat"
    rc, _, err = run(capsys, "render", str(files["good.obj"]), "--renderer", "torch", "--image-size", "8",
                     "--out", str(out))  # fmt: skip
    assert_one_line_error(rc, err, "nosuchformat")
    assert not (tmp_path / "a").exists()


def test_failure_keeps_folders_that_existed(capsys, tmp_path, files):
    (tmp_path / "kept").mkdir()
    rc, _, err = run(capsys, "fit", "--target", str(files["empty.obj"]), "--out", str(tmp_path / "kept"), "--quiet")
    assert_one_line_error(rc, err, "no faces")
    assert (tmp_path / "kept").is_dir()


def test_bad_data_root(capsys, tmp_path):
    root = tmp_path / "no-such-root"
    rc, _, err = run(capsys, "data", "video", "--asset", "ro_me/flamingo", "--data-root", str(root),
                     "--out", str(tmp_path / "video"), "--frames", "2")  # fmt: skip
    assert_one_line_error(rc, err, str(root), "--data-root", "VMR_DATA")
    assert not (tmp_path / "video").exists()


def test_unknown_asset(capsys, tmp_path):
    rc, _, err = run(capsys, "data", "video", "--asset", "nope/nothing", "--out", str(tmp_path / "video"),
                     "--frames", "2")  # fmt: skip
    line = assert_one_line_error(rc, err, "'nope/nothing'", "known")
    assert not line.split("error: ")[1].startswith('"')  # a KeyError's message, not its repr
    assert not (tmp_path / "video").exists()


def test_corrupt_checkpoint_on_resume(capsys, tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    rc, _, err = run(capsys, "fit", "--renderer", "torch", "--steps", "1", "--out", str(tmp_path), "--resume",
                     "--quiet")  # fmt: skip
    assert_one_line_error(rc, err, str(tmp_path / "checkpoint.pt"), "cannot be read", "delete it to start afresh")


def test_a_model_file_that_is_not_one_is_named_and_never_to_be_deleted(capsys, tmp_path):
    image = tmp_path / "photo.png"
    image.write_bytes(b"\x89PNG not a model")
    rc, _, err = run(capsys, "adapt", "--checkpoint", str(image), "--video", str(tmp_path), "--out", str(tmp_path / "o"))
    line = assert_one_line_error(rc, err, str(image), "cannot load a model")
    assert "delete" not in line


def test_a_bug_keeps_its_traceback(capsys, monkeypatch):
    """Errors outside the user-error types are not dressed up as the user's mistake."""
    import vmr.cli

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(vmr.cli, "cmd_info", broken)
    with pytest.raises(ZeroDivisionError):
        main(["info"])


def test_help_shows_every_default(capsys):
    for argv in (["fit"], ["render"], ["gradcheck"], ["data", "video"], []):
        rc, out, _ = run(capsys, *argv, "--help")
        out = " ".join(out.split())  # argparse wraps to the terminal's width
        assert rc == 0
        if argv == ["fit"]:
            assert "(default: auto)" in out and "(default: 200)" in out and "(default: outputs/fit)" in out
        if argv == ["render"]:
            assert "(default: 256)" in out and "(default: auto)" in out
        if argv == ["data", "video"]:
            assert "default: 0" in out  # --seed has no help text of its own


def test_no_warp_cuda_warning(tmp_path):
    """On a machine without a CUDA driver, loading warp prints no driver warning (a fresh process)."""
    import subprocess
    import sys

    code = "import renderers; print(renderers.available()['warp'])"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "NVIDIA CUDA driver" not in res.stderr + res.stdout


@pytest.mark.parametrize("device, words", [("gpu", "not a torch device"), ("cuda", "not usable here")])
def test_bad_or_unusable_device(capsys, tmp_path, files, device, words):
    import torch

    if device == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    rc, _, err = run(capsys, "render", str(files["good.obj"]), "--device", device, "--out", str(tmp_path / "o" / "x.png"))
    assert_one_line_error(rc, err, f"device '{device}'", words)
    assert not (tmp_path / "o").exists()


# every command with --device; the other arguments are only what parsing needs (the device is checked first)
DEVICE_COMMANDS = {
    "predict": ["--category", "bird", "x.png"],
    "evaluate": ["--checkpoint", "m.pt", "--data", "d"],
    "train": ["--data", "d"],
    "adapt": ["--category", "bird", "--video", "v"],
    "adapt-many": ["--category", "bird", "--video", "v"],
    "evaluate-video": ["--checkpoint", "acmr-vid=m.pt", "--video", "v"],
    "demo": [],
    "fit": [],
    "bench": [],
    "train-segmenter": ["--data", "d"],
}


@pytest.mark.parametrize("command", sorted(DEVICE_COMMANDS))
def test_every_command_checks_its_device_first(capsys, tmp_path, command):
    out = [] if command == "evaluate" else ["--out", str(tmp_path / "o")]  # evaluate writes no folder
    rc, _, err = run(capsys, command, *DEVICE_COMMANDS[command], "--device", "gpu", *out)
    assert_one_line_error(rc, err, "device 'gpu'", "not a torch device")
    assert not (tmp_path / "o").exists()


def test_render_output_without_an_image_suffix(capsys, tmp_path, files):
    rc, _, err = run(capsys, "render", str(files["good.obj"]), "--out", str(tmp_path / "o" / "picture"))
    assert_one_line_error(rc, err, "picture", ".png")
    assert not (tmp_path / "o").exists()


def test_output_folder_that_is_a_file(capsys, tmp_path):
    out = tmp_path / "file"
    out.write_text("")
    rc, _, err = run(capsys, "fit", "--out", str(out), "--steps", "1", "--quiet")
    assert_one_line_error(rc, err, str(out), "is a file")


def test_resume_with_other_settings_names_each(capsys, tmp_path):
    """Checked before any work: a checkpoint whose config has other views and sigma (the step count may differ)."""
    from dataclasses import asdict, replace

    from vmr.checkpoint import atomic_torch_save
    from vmr.fit import FitConfig

    saved = replace(FitConfig(renderer="torch"), views=3, sigma=1e-3, steps=50)
    atomic_torch_save({"config": asdict(saved), "step": 50}, tmp_path / "checkpoint.pt")
    rc, _, err = run(capsys, "fit", "--renderer", "torch", "--out", str(tmp_path), "--resume", "--quiet")
    assert_one_line_error(rc, err, str(tmp_path / "checkpoint.pt"), "views: checkpoint 3, now 8",
                          "sigma: checkpoint 0.001, now 0.0001", "only steps may change")  # fmt: skip
    assert "steps: checkpoint" not in err


def test_warnings_print_as_one_line_and_the_format_is_restored(capsys, monkeypatch):
    import sys
    import warnings

    import vmr.cli

    def show_two_warnings(args):  # what Python prints for a warning goes through warnings.formatwarning
        sys.stderr.write(warnings.formatwarning("frame 3 skipped", UserWarning, "x.py", 1))
        sys.stderr.write(warnings.formatwarning("old API", DeprecationWarning, "x.py", 1))
        return 0

    before = warnings.formatwarning
    monkeypatch.setattr(vmr.cli, "cmd_info", show_two_warnings)
    rc, _, err = run(capsys, "info")
    lines = err.strip().splitlines()
    assert rc == 0 and lines[0] == "vmr info: warning: frame 3 skipped", err
    assert "x.py:1: DeprecationWarning: old API" in lines[1]  # other categories keep Python's format
    assert warnings.formatwarning is before


def test_train_restart_mistakes(capsys, tmp_path):
    """--restart-ramp without --restart-from, and a restart file that is missing, each one line."""
    data = tmp_path / "data"
    data.mkdir()
    rc, _, err = run(capsys, "train", "--data", str(data), "--out", str(tmp_path / "o"), "--restart-ramp", "10")
    assert_one_line_error(rc, err, "--restart-ramp", "--restart-from")
    rc, _, err = run(capsys, "train", "--data", str(data), "--out", str(tmp_path / "o"), "--restart-from",
                     str(tmp_path / "w.pt"))  # fmt: skip
    assert_one_line_error(rc, err, "--restart-from", "w.pt", "no such model file")
    assert not (tmp_path / "o").exists()


def test_resume_hint_drops_the_restart_options():
    """A run started with --restart-from resumes from its own checkpoint: the printed command must not
    repeat --restart-from (which --resume refuses) or --restart-ramp (recorded in the checkpoint)."""
    argv = ["train", "--data", "D", "--restart-from", "w.pt", "--restart-ramp=50", "--out", "O"]
    assert _resume_hint(argv) == "vmr train --data D --out O --resume"
    assert _resume_hint(["train", "--out", "O", "--resume"]) == "vmr train --out O --resume"
