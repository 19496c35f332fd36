"""The one crop rule: boxes, point / mask / intrinsics round trips, errors."""

import numpy as np
import pytest

from vmr.data.crop import CropRecord, crop, crop_box, mask_bbox, record_for_bbox, record_for_mask


def _blob(h=120, w=160, cy=50, cx=70, ry=20, rx=35):
    yy, xx = np.mgrid[:h, :w]
    return ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1


def test_box_is_padded_square_about_the_mask():
    m = np.zeros((50, 60), bool)
    m[10:20, 5:45] = True  # 40 wide, 10 high
    assert mask_bbox(m) == (4.5, 9.5, 44.5, 19.5)
    x0, y0, x1, y1 = crop_box(mask_bbox(m), padding=0.15)
    assert x1 - x0 == pytest.approx(40 * 1.3) and y1 - y0 == pytest.approx(40 * 1.3)
    assert (x0 + x1) / 2 == pytest.approx(24.5) and (y0 + y1) / 2 == pytest.approx(14.5)


def test_point_round_trip_and_edges():
    rng = np.random.default_rng(0)
    rec = record_for_bbox((10.3, 20.1, 90.7, 50.2), 64, (120, 160), 0.15, scale_jitter=1.1, shift_jitter=(0.02, -0.03))
    p = rng.uniform(-50, 200, (100, 2))
    np.testing.assert_allclose(rec.to_frame(rec.to_crop(p)), p, atol=1e-9)
    np.testing.assert_allclose(rec.to_crop(rec.to_frame(p)), p, atol=1e-9)
    x0, y0, x1, y1 = rec.box
    np.testing.assert_allclose(rec.to_crop(np.array([[x0, y0], [x1, y1]])), [[-0.5, -0.5], [63.5, 63.5]], atol=1e-9)
    rec2 = CropRecord.from_dict(rec.to_dict())
    assert rec2 == rec


def test_intrinsics_follow_the_crop():
    K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])
    rec = record_for_bbox((30, 20, 100, 80), 48, (120, 160))
    X = np.random.default_rng(1).uniform(-1, 1, (20, 3)) + [0, 0, 5]
    uv = (X[:, :2] / X[:, 2:]) @ K[:2, :2].T + K[:2, 2]
    Kc = rec.crop_intrinsics(K)
    uvc = (X[:, :2] / X[:, 2:]) @ Kc[:2, :2].T + Kc[:2, 2]
    np.testing.assert_allclose(uvc, rec.to_crop(uv), atol=1e-9)


def test_mask_and_image_round_trip():
    m = _blob()
    img = np.zeros((*m.shape, 3), np.uint8)
    img[m] = (200, 30, 10)
    ci, cm, rec = crop(img, m, 64)
    assert ci.shape == (64, 64, 3) and ci.dtype == np.uint8 and cm.shape == (64, 64)
    # the object fills the crop up to the padding: 1 / 1.3 of the side
    ys, xs = np.nonzero(cm)
    assert (xs.max() - xs.min() + 1) / 64 == pytest.approx(1 / 1.3, abs=0.04)
    back = rec.uncrop_mask(cm)
    iou = (back & m).sum() / (back | m).sum()
    assert iou > 0.93
    # image colour inside the object survives
    assert ci[32, 32, 0] > 150
    assert record_for_mask(m, 64) == rec


def test_box_outside_the_frame_is_filled():
    m = np.zeros((40, 40), bool)
    m[0:10, 0:10] = True
    img = np.full((40, 40, 3), 255, np.uint8)
    ci, cm, rec = crop(img, m, 32)
    assert rec.box[0] < 0 and ci[0, 0].sum() == 0  # constant (black) border
    assert rec.crop_image(img, border="replicate")[0, 0].sum() == 3 * 255


def test_errors():
    with pytest.raises(ValueError, match="empty"):
        mask_bbox(np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="empty"):
        crop(np.zeros((10, 10, 3)), np.zeros((10, 10)), 16)
    with pytest.raises(ValueError, match="differ in size"):
        crop(np.zeros((10, 12, 3)), np.ones((10, 10)), 16)
    rec = record_for_bbox((0, 0, 5, 5), 16, (10, 10))
    with pytest.raises(ValueError, match="frame_size"):
        rec.crop_image(np.zeros((11, 10)))
