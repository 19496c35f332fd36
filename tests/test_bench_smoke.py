"""Smoke test of ``vmr bench``: the suite runs end to end at toy sizes and writes its JSON and plots.

Torch backend only, one timed run per case, a small dense subset: a few seconds.
"""

from __future__ import annotations

import json

from vmr_bench import driver as bench_driver


def test_bench_tiny_torch(tmp_path, capsys):
    argv = [
        "--tiny", "--backends", "torch", "--repeats", "1", "--warmup", "0", "--dense-subset", "4000",
        "--cases", "sphere80-b2-16,sphere80-b1-24,sphere320-b1-24,sphere80-b1-16", "--out", str(tmp_path),
    ]  # fmt: skip
    assert bench_driver.main(argv) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["complete"] is True
    assert data["machine"]["torch"] and data["machine"]["cpu_count"]
    names = [c["name"] for c in data["cases"]]
    assert set(names) == {"sphere80-b2-16", "sphere80-b1-24", "sphere320-b1-24", "sphere80-b1-16"}
    for case in data["cases"]:
        t = case["backends"]["torch"]
        assert t["status"] == "ok", t
        assert case["relevant_pairs"] > 0
        for key in ("fwd", "bwd", "total"):
            assert t[key]["median"] > 0
        assert t["ns_per_pair"]["total"] > 0
        assert t["first_call_s"] > 0
        assert t["threads"]["torch_threads"] >= 1
        assert case["dense"]["status"] == "ok" and case["dense"]["mode"] == "estimate"
        assert case["dense"]["check"]["ok"], case["dense"]["check"]
    # the shared case is in both scaling series
    shared = next(c for c in data["cases"] if c["name"] == "sphere80-b1-24")
    assert set(shared["groups"]) == {"faces", "pixels"}
    assert {t["id"] for t in data["targets"]} >= {"dense_100x", "ns_per_pair_30", "torch_20x", "pair_cost_flat"}
    for png in ("time_vs_faces.png", "time_vs_pixels.png", "ns_per_pair_vs_faces.png"):
        assert (tmp_path / png).stat().st_size > 1000
    md = (tmp_path / "table.md").read_text()
    assert "| sphere80-b2-16 |" in md and "Targets:" in md and "PyTorch3D" in md
    assert "| case |" in capsys.readouterr().out


def test_compare_flags_a_wrong_backend():
    import torch

    from vmr_bench import bm_raster

    ref = (torch.zeros(1, 4, 8, 8), torch.ones(5), torch.ones(7))
    same = bm_raster.compare(ref, (ref[0] + 1e-5, ref[1] * 1.001, ref[2]))
    assert same["ok"]
    off = bm_raster.compare(ref, (ref[0] + 1e-2, ref[1], ref[2]))
    assert not off["ok"]
    bad_grad = bm_raster.compare(ref, (ref[0], ref[1] * 1.1, ref[2]))
    assert not bad_grad["ok"]


def test_vmr_finds_bench_through_its_entry_point():
    """``vmr bench`` reaches vmr_bench.driver by the entry-point group ``vmr.commands`` (vmr/cli.py
    imports no benchmark module): the parsed command runs the driver's ``run``."""
    from importlib.metadata import entry_points

    from vmr.cli import build_parser

    (ep,) = [e for e in entry_points(group="vmr.commands") if e.name == "bench"]
    assert ep.load() is bench_driver.add_bench_command
    args = build_parser().parse_args(["bench", "--tiny", "--list"])
    assert args.func is bench_driver.run
