"""The procedural bird's wader build (``procedural/wader@N``): the bird's topology and keypoint
vertices, a longer neck held forward and long legs trailing, watertight outward parts, and the
fliers (``procedural/bird@N``) unchanged by it."""

from __future__ import annotations

import numpy as np
import pytest

from vmr.data import registry as reg
from vmr.data.assets import signed_volume
from vmr.data.collection import expand_assets, is_held_out
from vmr.data.keypoints import KEYPOINT_NAMES, keypoints_for
from vmr.data.procedural import procedural_bird, procedural_wader


def _kp(mesh):
    names, idx = keypoints_for(mesh)
    return {n: mesh.vertices[i] for n, i in zip(names, idx)}


@pytest.mark.parametrize("seed", [1, 4, 7])
def test_a_wader_is_a_bird_of_the_same_topology(seed):
    w, b = procedural_wader(seed, num_frames=8), procedural_bird(seed, num_frames=8)
    assert w.category == "bird" and w.topology == "procedural_bird" and w.name == f"procedural_wader_{seed}"
    assert w.vertices.shape == b.vertices.shape
    np.testing.assert_array_equal(w.faces, b.faces)
    np.testing.assert_array_equal(w.meta["part"], b.meta["part"])
    assert w.meta["keypoints"] == b.meta["keypoints"]
    names, idx = keypoints_for(w)
    assert names == KEYPOINT_NAMES["bird"] and idx.tolist() == [w.meta["keypoints"][n] for n in names]
    assert not np.array_equal(w.vertices, b.vertices)
    part, pn = w.meta["part"], w.meta["part_names"]
    assert signed_volume(w.vertices, w.faces) > 0
    for name in [n for n in pn if not n.endswith("_shoulder")]:  # "*_shoulder" names a pivot, not a part
        f = w.faces[(part[w.faces] == pn.index(name)).all(1)]
        assert len(f), name
        for v in (w.vertices, w.frame(3.0)):
            assert signed_volume(v, f) > 0, f"{name} is inside-out"


def test_waders_reach_further_forward_and_back_than_fliers():
    """Beak ahead of the body by more, feet behind the tail root, the back of the neck on top."""
    for seed in range(1, 9):
        w, b = _kp(procedural_wader(seed, num_frames=2)), _kp(procedural_bird(seed, num_frames=2))
        reach_w, reach_b = w["beak"][2] - w["back"][2], b["beak"][2] - b["back"][2]
        assert reach_w > reach_b + 0.15, (seed, reach_w, reach_b)
        assert w["beak"][2] == max(p[2] for p in w.values())
        for foot in ("left_foot", "right_foot"):
            assert w[foot][2] < w["belly"][2] - 0.3, (seed, foot)  # trailing, not hanging
            assert w[foot][2] < b[foot][2] - 0.2
        assert w["neck"][1] > w["belly"][1] and w["crown"][1] > w["beak"][1] - 0.05
        assert w["left_eye"][0] > 0 > w["right_eye"][0]


def test_wader_assets_group_and_hold_out():
    m = reg.load_asset("procedural/wader@3")
    assert m.category == "bird" and m.topology == "procedural_bird" and m.meta["asset"] == "procedural/wader@3"
    np.testing.assert_array_equal(m.vertices, procedural_wader(3).vertices)
    names = expand_assets("procedural_waders")
    assert names == [f"procedural/wader@{k}" for k in reg.TRAINING_SEEDS]
    both = expand_assets("procedural_birds,procedural_waders")
    assert [n for n in both if is_held_out(n, ["wader@3"])] == ["procedural/wader@3"]
