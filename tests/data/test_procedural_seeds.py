"""Procedural birds of several seeds as collection assets: ``procedural/bird@N``, the
``procedural_birds`` group, seed ranges, hold-out by bare name, one keypoint table for every seed."""

from __future__ import annotations

import numpy as np
import pytest

from vmr.data import procedural
from vmr.data import registry as reg
from vmr.data.assets import normalize
from vmr.data.collection import CollectionConfig, expand_assets, is_held_out, write_collection
from vmr.data.dataset import RenderedCollection
from vmr.data.keypoints import KEYPOINT_NAMES, keypoints_for, keypoints_for_topology


def test_two_seeds_are_two_identities_of_one_topology():
    a, b = reg.load_asset("procedural/bird@1"), reg.load_asset("procedural/bird@2")
    assert a.meta["asset"] == "procedural/bird@1" and a.meta["seed"] == 1 and b.meta["seed"] == 2
    assert a.topology == b.topology == "procedural_bird"
    # same topology: vertex count and faces identical, so keypoint indices carry over
    assert a.vertices.shape == b.vertices.shape
    np.testing.assert_array_equal(a.faces, b.faces)
    # different identity: shape (after removing position and scale) and colours differ
    na, nb = normalize(a), normalize(b)
    assert np.abs(na.vertices - nb.vertices).max() > 0.05
    extent_a, extent_b = np.ptp(na.vertices, axis=0), np.ptp(nb.vertices, axis=0)
    assert np.abs(extent_a / extent_a.max() - extent_b / extent_b.max()).max() > 0.02
    assert np.abs(a.vertex_colors - b.vertex_colors).max() > 0.1
    # one keypoint table (keypoints.json "procedural_bird") for every seed, and it is the
    # structural choice each seed's builder records in meta
    names_a, idx_a = keypoints_for(a)
    names_b, idx_b = keypoints_for(b)
    assert names_a == names_b == KEYPOINT_NAMES["bird"]
    np.testing.assert_array_equal(idx_a, idx_b)
    np.testing.assert_array_equal(idx_a, keypoints_for_topology("procedural_bird")[1])
    for m in (a, b):
        assert [m.meta["keypoints"][n] for n in names_a] == idx_a.tolist()
    assert (idx_a >= 0).all()


def test_seed_names_and_their_errors():
    assert reg.split_seed("procedural/bird@7") == ("procedural/bird", 7)
    assert reg.split_seed("ro_me/eagle") == ("ro_me/eagle", None)
    assert reg.procedural_name("bird", 0) == "procedural/bird" and reg.procedural_name("bird", 7) == "procedural/bird@7"
    # the unsuffixed name is seed 0 (the demo's), "@0" the same bird; seed= still works without a suffix
    seed0 = reg.load_asset("procedural/bird@0")
    assert seed0.meta["asset"] == "procedural/bird"
    np.testing.assert_array_equal(seed0.vertices, reg.load_asset("procedural/bird").vertices)
    assert reg.load_asset("procedural/bird", seed=3).meta["asset"] == "procedural/bird@3"
    np.testing.assert_array_equal(reg.load_asset("procedural/bird@3").vertices,
                                  reg.load_asset("procedural/bird", seed=3).vertices)  # fmt: skip
    assert reg.DEMO_SEED not in reg.TRAINING_SEEDS and len(set(reg.TRAINING_SEEDS)) == 8
    with pytest.raises(ValueError, match="non-negative integer"):
        reg.load_asset("procedural/bird@x")
    with pytest.raises(ValueError, match="non-negative integer"):
        reg.load_asset("procedural/bird@-1")
    with pytest.raises(ValueError, match="only for procedural"):
        reg.load_asset("ro_me/eagle@3")
    with pytest.raises(ValueError, match="seed=5"):
        reg.load_asset("procedural/bird@3", seed=5)
    with pytest.raises(ValueError, match="seed range"):
        reg.expand_seed_range("procedural/bird@3..1")


def test_group_alias_ranges_and_hold_out():
    birds = expand_assets("procedural_birds")
    assert birds == [f"procedural/bird@{k}" for k in range(1, 9)]
    assert expand_assets("procedural/bird@1..8") == birds == expand_assets("procedural/bird@1..@8")
    assert "procedural/bird" not in birds  # seed 0 stays the demo's
    names = expand_assets("ro_me_birds,procedural_birds")
    assert len(names) == len(reg.RO_ME_BIRDS) + 1 + 8 and names[-8:] == birds
    held = [n for n in names if is_held_out(n, ["flamingo"])]
    assert held == ["ro_me/flamingo"]
    assert [n for n in names if is_held_out(n, ["bird@3"])] == ["procedural/bird@3"]


def test_collection_of_the_group_renders(tmp_path):
    cfg = CollectionConfig(assets=["procedural_birds"], n=4, size=32, renderer="fast", background="solid", seed=0,
                           hold_out=["bird@2"])  # fmt: skip
    index = write_collection(cfg, tmp_path / "coll", progress=False)
    assert [s["asset"] for s in index["samples"]] == [f"procedural/bird@{k}" for k in range(1, 5)]
    assert len(index["assets"]) == 8
    kp = {tuple(a["keypoint_indices"]) for a in index["assets"].values()}
    assert len(kp) == 1 and min(next(iter(kp))) >= 0
    assert {a["topology"] for a in index["assets"].values()} == {"procedural_bird"}
    assert [n for n, a in index["assets"].items() if a["held_out"]] == ["procedural/bird@2"]
    assert index["samples"][1]["split"] == "test"
    ds = RenderedCollection(tmp_path / "coll", split="all")
    masks = [ds[i]["mask"] for i in range(len(ds))]
    assert len(masks) == 4 and all(float(np.asarray(m).mean()) > 0.05 for m in masks)


@pytest.mark.parametrize("kind", sorted(set(reg.PROCEDURAL_KINDS) | set(procedural.BUILDERS)))
def test_every_procedural_kind_has_a_builder_category_and_topology(kind):
    """The two tables of procedural kinds (the registry's category and topology, the module's builders)
    name the same kinds, and each kind's mesh carries the registry's category and topology."""
    assert kind in reg.PROCEDURAL_KINDS and kind in procedural.BUILDERS
    category, topology = reg.PROCEDURAL_KINDS[kind]
    mesh = reg.load_asset(f"procedural/{kind}@1")
    assert mesh.topology == topology and mesh.category == category
