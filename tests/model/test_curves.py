"""``vmr curves`` / :mod:`vmr.model.curves`: the log read back (a resumed run's repeated steps, the last row
winning), the running mean, the figure written, and mistakes named."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vmr.model.curves import phase_starts, plot_curves, read_log, running_mean


def _write_log(path, rows):
    path.write_text("stage,step,key,value\n" + "".join(f"{s},{t},{k},{v}\n" for s, t, k, v in rows))
    return path


def _run_log(path):
    rows = []
    for stage, n in (("stage1", 60), ("stage2", 40)):
        for step in range(10, n + 1, 10):
            phase = "warmup" if step <= n // 2 else "main"
            rows += [(stage, step, "mask", 1.0 / step), (stage, step, "total", 2.0 / step),
                     (stage, step, "lr", 1e-4), (stage, step, f"phase_{phase}", 1)]  # fmt: skip
        rows += [(stage, n, "val_iou_hard", 0.5), (stage, n, "val_iou", 0.6), (stage, n, "val_pck", 0.4),
                 (stage, n, "val_images", 8)]
    rows += [("stage1", 20, "mask", 99.0), ("stage1", 30, "mask", 98.0)]  # a resumed run logging 20, 30 again
    return _write_log(path, rows)


def test_read_log_keeps_the_last_row_of_a_step(tmp_path):
    log = read_log(_run_log(tmp_path / "log.csv"))
    assert list(log) == ["stage1", "stage2"]
    steps, values = log["stage1"]["mask"]
    assert steps.tolist() == [10, 20, 30, 40, 50, 60]
    assert values.tolist() == [0.1, 99.0, 98.0, 0.025, 0.02, 1 / 60]
    assert log["stage2"]["val_iou"][0].tolist() == [40]
    assert phase_starts(log["stage1"]) == [("warmup", 10), ("main", 40)]


def test_running_mean():
    v = np.array([1.0, 3.0, 5.0, 7.0])
    assert running_mean(v, 2).tolist() == [1.0, 2.0, 4.0, 6.0]
    assert running_mean(v, 10).tolist() == [1.0, 2.0, 3.0, 4.0]
    assert running_mean(v, 1) is v


def test_plot_curves_writes_a_png_per_stage_column(tmp_path):
    png = plot_curves(_run_log(tmp_path / "log.csv"), tmp_path / "c.png", window=3)
    with Image.open(png) as im:
        assert im.format == "PNG" and im.width > im.height  # two stage columns side by side
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.png", "log.csv"]  # no temporary file left


def test_curves_command_and_its_mistakes(tmp_path, capsys):
    from vmr.cli import main

    _run_log(tmp_path / "log.csv")
    assert main(["curves", str(tmp_path)]) == 0
    assert (tmp_path / "curves.png").is_file()
    assert main(["curves", str(tmp_path / "nothing")]) == 2
    assert "no such training log" in capsys.readouterr().err
    _write_log(tmp_path / "empty.csv", [])
    assert main(["curves", str(tmp_path / "empty.csv")]) == 2
    assert "has no rows yet" in capsys.readouterr().err
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    assert main(["curves", str(tmp_path / "other.csv")]) == 2
    assert "not a vmr train log" in capsys.readouterr().err
    _write_log(tmp_path / "bad.csv", [("stage1", "x", "mask", 1)])
    assert main(["curves", str(tmp_path / "bad.csv")]) == 2
    assert "line 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["curves", str(tmp_path), "--window", "0"])
