"""DAVIS background sources on frames of any size (DavisRegions' min_side is larger than small frames)."""

import numpy as np
import pytest
from PIL import Image

from vmr.data.backgrounds import DavisInpainted, DavisRegions, make_background_source

RED, GREEN = (255, 0, 0), (0, 255, 0)


def _fake_davis(root, hw, box, n=2, sequence="cows"):
    """DAVIS layout under ``root``: n green frames of size ``hw`` whose masked animal (rows r0:r1,
    columns c0:c1 of ``box``) is painted red. PNG frames, so the colours stay exact."""
    fdir = root / "davis2016" / "JPEGImages" / "480p" / sequence
    mdir = root / "davis2016" / "Annotations" / "480p" / sequence
    fdir.mkdir(parents=True)
    mdir.mkdir(parents=True)
    r0, r1, c0, c1 = box
    for i in range(n):
        rgb = np.zeros((*hw, 3), np.uint8)
        rgb[:] = GREEN
        rgb[r0:r1, c0:c1] = RED
        mask = np.zeros(hw, np.uint8)
        mask[r0:r1, c0:c1] = 255
        Image.fromarray(rgb).save(fdir / f"{i:05d}.png")
        Image.fromarray(mask).save(mdir / f"{i:05d}.png")
    return root


@pytest.mark.parametrize("hw", [(40, 80), (95, 60), (96, 200)])
def test_regions_of_frames_smaller_than_min_side_avoid_the_animal(tmp_path, hw):
    """Frames shorter than min_side (96) give squares of their shorter side that miss the
    dilated mask: no red pixel (an animal pixel) reaches the background."""
    root = _fake_davis(tmp_path, hw, (0, 4, 0, 4))  # animal in the top-left corner
    src = DavisRegions(root, margin=2)
    rng = np.random.default_rng(0)
    for _ in range(6):
        r = src.free_region(rng, *src._frame(rng))
        assert r is not None
        y, x, side = r
        assert side == min(min(hw), 96) if min(hw) <= 96 else 96 <= side <= min(hw)
        assert y + side <= hw[0] and x + side <= hw[1] and (y >= 7 or x >= 7)  # clear of the 4 + 2 px mask
        bg = src.sample(rng, 16)
        assert bg.shape == (16, 16, 3) and bg.dtype == np.float32
        assert float(bg[..., 0].max()) < 0.02 and float(bg[..., 1].min()) > 0.98


def test_small_frames_with_no_free_square_fall_back_to_inpainting(tmp_path):
    root = _fake_davis(tmp_path, (30, 30), (10, 20, 10, 20))  # every 30 px square holds the animal
    src = DavisRegions(root, margin=1)
    rng = np.random.default_rng(1)
    assert src.free_region(rng, *src._frame(rng)) is None
    bg = src.sample(rng, 12)
    assert bg.shape == (12, 12, 3) and np.isfinite(bg).all()


@pytest.mark.parametrize("hw", [(1, 9), (7, 5), (50, 70)])
def test_inpainted_and_mixed_sources_take_small_frames(tmp_path, hw):
    root = _fake_davis(tmp_path, hw, (0, 1, 0, 1))
    rng = np.random.default_rng(2)
    for source in (DavisInpainted(root, margin=1), make_background_source("mixed", root)):
        bg = source.sample(rng, 8)
        assert bg.shape == (8, 8, 3) and 0.0 <= float(bg.min()) and float(bg.max()) <= 1.0


def test_min_side_must_be_positive(tmp_path):
    root = _fake_davis(tmp_path, (20, 20), (0, 2, 0, 2))
    with pytest.raises(ValueError, match="min_side"):
        DavisRegions(root, min_side=0)


BLUE = (0, 0, 255)


def _paint_sequence(root, sequence, colour, hw=(120, 160)):
    """Overwrite one fake sequence's frames with ``colour`` (its animal box stays masked)."""
    fdir = root / "davis2016" / "JPEGImages" / "480p" / sequence
    for f in fdir.glob("*.png"):
        rgb = np.zeros((*hw, 3), np.uint8)
        rgb[:] = colour
        Image.fromarray(rgb).save(f)


@pytest.mark.parametrize("kind", ["davis", "davis-inpaint", "mixed"])
def test_excluded_sequences_never_give_a_background(tmp_path, kind):
    box = (10, 30, 10, 30)
    _fake_davis(tmp_path, (120, 160), box, sequence="kept")
    _fake_davis(tmp_path, (120, 160), box, sequence="scored")
    _paint_sequence(tmp_path, "scored", BLUE)
    rng = np.random.default_rng(0)
    src = make_background_source(f"{kind}:exclude=scored", tmp_path)
    for _ in range(20):
        bg = np.asarray(src.sample(rng, 32))
        assert not (bg[..., 2] > 0.8).any(), "a pixel of the excluded sequence"
    # without the exclusion the scored sequence does show up
    src = make_background_source(kind, tmp_path)
    assert any((np.asarray(src.sample(rng, 32))[..., 2] > 0.8).any() for _ in range(40))


def test_bad_exclusions_are_refused(tmp_path):
    _fake_davis(tmp_path, (120, 160), (10, 30, 10, 30), sequence="only")
    with pytest.raises(ValueError, match="no DAVIS sequence"):
        make_background_source("mixed:exclude=nope", tmp_path)
    with pytest.raises(ValueError, match="excludes every DAVIS sequence"):
        make_background_source("davis:exclude=only", tmp_path)
    with pytest.raises(ValueError, match="exclude=SEQ"):
        make_background_source("davis:only=x", tmp_path)


@pytest.mark.parametrize("kind", ["clutter", "synthetic", "natural", "procedural"])
def test_procedural_backgrounds_are_seeded_textured_and_in_range(kind):
    src = make_background_source(kind)
    a = src.sample(np.random.default_rng(3), 64)
    b = src.sample(np.random.default_rng(3), 64)
    c = src.sample(np.random.default_rng(4), 64)
    assert a.shape == (64, 64, 3) and a.dtype == np.float32
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 0.0 <= a.min() and a.max() <= 1.0


def test_clutter_has_texture_that_a_gradient_lacks():
    import cv2

    from vmr.data.backgrounds import Clutter, Solid

    def roughness(img):  # mean |second difference| along x after a blur that removes pixel noise: ~0 for a gradient
        return float(np.abs(np.diff(cv2.GaussianBlur(img, (0, 0), 2.0), n=2, axis=1)).mean())

    rng = np.random.default_rng(0)
    clutter = np.mean([roughness(Clutter().sample(rng, 96)) for _ in range(8)])
    solid = np.mean([roughness(Solid().sample(rng, 96)) for _ in range(8)])
    assert clutter > 2 * solid


def test_natural_textures_have_a_falling_spectrum_and_photographic_saturation():
    import cv2

    from vmr.data.backgrounds import Clutter, Natural, _pink_field

    rng = np.random.default_rng(0)
    # the 1/f field: the power of the lowest frequency band exceeds the highest band's by orders of magnitude
    power = np.abs(np.fft.fft2(_pink_field(rng, 64, 1.2, 1.0, 0.0))) ** 2
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(64), np.fft.fftfreq(64)))
    assert power[(f > 0) & (f < 0.05)].mean() > 100 * power[f > 0.4].mean()

    def saturation(img):
        return float(cv2.cvtColor(img, cv2.COLOR_RGB2HSV)[..., 1].mean())

    natural = [Natural().sample(rng, 64) for _ in range(16)]
    clutter = [Clutter().sample(rng, 64) for _ in range(16)]
    assert np.mean([saturation(x) for x in natural]) < np.mean([saturation(x) for x in clutter])
    # textured everywhere: no draw is a flat colour
    assert min(float(x.std(axis=(0, 1)).max()) for x in natural) > 0.01


def test_natural_settings_are_checked():
    from vmr.data.backgrounds import Natural

    with pytest.raises(ValueError, match="motion_p"):
        Natural(motion_p=1.5)


def test_clutter_settings_are_checked():
    from vmr.data.backgrounds import Clutter

    with pytest.raises(ValueError, match="octaves"):
        Clutter(octaves=0)
    with pytest.raises(ValueError, match="shapes"):
        Clutter(shapes=(5, 2))
