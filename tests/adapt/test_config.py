"""AdaptConfig / AdaptWeights: the paper's settings, batch by device, withheld frames, checks, round trip."""

import dataclasses

import pytest

from vmr.adapt.config import (
    LEARNING_RATE,
    PAPER_LAPLACIAN_WEIGHT,
    PAPER_LEARNING_RATE,
    AdaptConfig,
    AdaptWeights,
    with_overrides,
)
from vmr.model.losses import LossWeights
from vmr.model.train import LAPLACIAN_WEIGHT as TRAIN_LAPLACIAN


def test_defaults_are_the_papers_appendix_settings():
    c = AdaptConfig()
    assert (c.window_size, c.stride, c.iterations, c.camera_hypotheses) == (50, 10, 40, 4)
    # the learning rate is the measured deviation (vmr.adapt.config's LEARNING_RATE comment); the paper's is kept
    assert (c.lr, LEARNING_RATE, PAPER_LEARNING_RATE) == (1e-5, 1e-5, 1e-4)
    assert (c.warmup_iterations, c.camera_lr_scale, c.deform_lr_scale, c.detach_base_invariance) == (0, 1.0, 1.0, False)
    w = c.weights
    assert (w.mask, w.texture, w.arap, w.texture_invariance, w.part, w.base_invariance) == (0.1, 0.5, 2.0, 2.0, 1.0,
                                                                                               1.0)
    assert PAPER_LAPLACIAN_WEIGHT == 0.0006


def test_laplacian_keeps_the_trainers_measured_balance_against_the_silhouette_terms():
    w = AdaptWeights()
    trainer_ratio = TRAIN_LAPLACIAN / LossWeights().mask
    assert w.laplacian == pytest.approx(trainer_ratio * (w.mask + w.base_invariance))


def test_batch_size_defaults_by_device_and_stays_when_given():
    assert AdaptConfig().resolved("cpu").batch_size == 8
    assert AdaptConfig().resolved("cuda").batch_size == 16
    assert AdaptConfig(batch_size=3).resolved("cuda").batch_size == 3


def test_withheld_frames_are_two_modulo_five():
    c = AdaptConfig()
    assert [i for i in range(20) if c.is_withheld(i)] == [2, 7, 12, 17]
    assert not any(AdaptConfig(withhold_masks_every=0).is_withheld(i) for i in range(20))


def test_every_loss_can_be_switched_off_but_not_all():
    names = [f.name for f in dataclasses.fields(AdaptWeights)]
    on = AdaptWeights().active()
    assert set(on) == set(names) - {"coefficient_anchor"}  # the paper's losses; the anchor is an opt-in addition
    for name in on:
        w = dataclasses.replace(AdaptWeights(), **{name: 0.0})
        assert name not in w.active() and len(w.active()) == len(on) - 1
    with pytest.raises(ValueError, match="every loss weight is 0"):
        AdaptConfig(weights=AdaptWeights(**{n: 0.0 for n in names}))


@pytest.mark.parametrize("field,value", [("window_size", 0), ("stride", 1.5), ("iterations", -1), ("batch_size", 0),
                                         ("withhold_masks_every", 1), ("lr", 0.0), ("camera_hypotheses", 0),
                                         ("stride", 60)])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"AdaptConfig.{field}"):
        AdaptConfig(**{field: value})
    with pytest.raises(ValueError, match="AdaptWeights.mask"):
        AdaptWeights(mask=-1.0)


def test_round_trip_through_a_dict():
    c = AdaptConfig(window_size=4, stride=2, weights=AdaptWeights(part=0.0), batch_size=2, texture_size=(8, 16))
    assert AdaptConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown fields"):
        AdaptConfig.from_dict({**c.to_dict(), "bogus": 1})


def test_overrides_set_loss_weights_and_settings_and_name_what_is_wrong():
    base = AdaptConfig()
    c = with_overrides(base, "arap=0, deform_lr_scale=10,lr=1e-4,warmup_iterations=5")
    assert (c.weights.arap, c.deform_lr_scale, c.lr, c.warmup_iterations) == (0.0, 10.0, 1e-4, 5)
    assert isinstance(c.warmup_iterations, int) and c.weights.mask == base.weights.mask  # the rest unchanged
    assert with_overrides(base, "default") == base and with_overrides(base, "") == base
    assert with_overrides(base, "blend_windows=1").blend_windows is True
    assert with_overrides(dataclasses.replace(base, blend_windows=True), "blend_windows=0").blend_windows is False
    with pytest.raises(ValueError, match="blend_windows='yes'"):
        AdaptConfig(blend_windows="yes")
    for spec, match in (("arap", "not NAME=VALUE"), ("window_size=3", "unknown name 'window_size'"),
                        ("arap=x", "is not a number"), ("warmup_iterations=1.5", "not an integer"),
                        ("arap=-1", "AdaptWeights.arap"), ("deform_lr_scale=-1", "deform_lr_scale"),
                        ("blend_windows=2", "not 0 or 1")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            with_overrides(base, spec)
