"""``vmr fit``: outputs, resume, and the same run on every backend ending at the same mesh."""

import json

import numpy as np
import pytest

import renderers
from vmr.cli import main
from vmr.fit import FitConfig, fit

SHORT = dict(views=4, steps=25, image_size=48, eval_size=64, frames=5, save_every=10)


@pytest.fixture(scope="module")
def torch_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit_torch")
    return out, fit(FitConfig(renderer="torch", **SHORT), out, progress=False)


def test_outputs_and_progress(torch_run):
    out, summary = torch_run
    for name in ("mesh.obj", "fit.gif", "loss.png", "summary.json", "checkpoint.pt", "vertices.npy"):
        assert (out / name).stat().st_size > 0, name
    saved = json.loads((out / "summary.json").read_text())
    assert saved["iou"] == summary["iou"]
    first, last = summary["config"], summary["final_loss"]
    assert first["steps"] == 25 and last["step"] == 24
    import trimesh

    mesh = trimesh.load(out / "mesh.obj", process=False)
    assert len(mesh.vertices) == 642 and mesh.visual.vertex_colors.shape == (642, 4)
    assert summary["iou"] > 0.6  # a short run already moves the sphere toward the target


def test_resume_continues_from_checkpoint(torch_run, tmp_path):
    out, summary = torch_run
    resumed = fit(FitConfig(renderer="torch", **SHORT), out, resume=True, progress=False)
    assert resumed["steps_run"] == 0
    assert resumed["iou"] == pytest.approx(summary["iou"])
    with pytest.raises(ValueError, match="different configuration"):
        fit(FitConfig(renderer="torch", **{**SHORT, "steps": 30}), out, resume=True, progress=False)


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


def test_cli_fit_rejects_unknown_renderer(tmp_path):
    with pytest.raises(renderers.BackendUnavailableError, match="available"):
        main(["fit", "--renderer", "nope", "--steps", "1", "--out", str(tmp_path), "--quiet"])


def test_cli_render_and_gradcheck(tmp_path, capsys):
    png = tmp_path / "x.png"
    assert main(["render", "--image-size", "32", "--out", str(png), _default_mesh(tmp_path)]) == 0
    from PIL import Image

    assert Image.open(png).size == (32, 32)
    assert main(["gradcheck", "--renderers", "torch", "--modes", "softmax-prod-vertex", "--image-size", "12"]) == 0
    assert "torch vs finite diff" in capsys.readouterr().out
    assert main(["info"]) == 0


def _default_mesh(tmp_path):
    from vmr.fit import write_obj
    from vmr.shapes import default_target

    v, f, c = default_target(2)
    path = tmp_path / "t.obj"
    write_obj(path, v, f, c)
    return str(path)
