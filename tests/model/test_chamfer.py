"""vmr.eval.chamfer: exact surface moments, normalisation invariance, and the Chamfer protocol on known meshes."""

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from vmr.eval.chamfer import ChamferProtocol, chamfer_distance, normalize_mesh, surface_moments

# 2k points keep each case well under a second; the sampling floor is then ~0.02 extent
FAST = ChamferProtocol(num_points=2000, yaw_starts=1)


def _teardrop() -> tuple[np.ndarray, np.ndarray]:
    """A shape with no symmetry under a half turn about +y: fat at +z, thin at -z, a bump at +x."""
    s = trimesh.creation.icosphere(subdivisions=3)
    v = s.vertices * np.array([0.8, 0.6, 1.6])
    v[:, 0] *= 1.0 + 0.6 * (v[:, 2] > 0) * v[:, 2] / 1.6
    v[:, 1] *= 1.0 + 0.6 * (v[:, 2] > 0) * v[:, 2] / 1.6
    v[:, 0] += 0.4 * np.clip(v[:, 0], 0, None) ** 2
    return v, np.asarray(s.faces)


def test_surface_moments_of_a_unit_square():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    centre, rms = surface_moments(v, f)
    np.testing.assert_allclose(centre, [0.5, 0.5, 0.0], atol=1e-12)
    # E[(x - 1/2)^2 + (y - 1/2)^2] over the unit square = 1/12 + 1/12
    assert rms == pytest.approx(math.sqrt(1.0 / 6.0), rel=1e-12)


def test_normalisation_is_invariant_to_similarity_transforms():
    v, f = _teardrop()
    rot = Rotation.from_rotvec([0.3, -0.7, 0.2]).as_matrix()
    a, _ = normalize_mesh(v, f, extent=2.0)
    b, _ = normalize_mesh(3.7 * v @ rot.T + np.array([4.0, -1.0, 2.5]), f, extent=2.0)
    np.testing.assert_allclose(b, a @ rot.T, atol=1e-9)
    centre, rms = surface_moments(a, f)
    np.testing.assert_allclose(centre, 0.0, atol=1e-12)
    assert rms == pytest.approx(1.0, rel=1e-12)  # extent / 2


def test_identical_mesh_is_at_the_sampling_floor():
    v, f = _teardrop()
    r = chamfer_distance(v, f, v, f, FAST)
    assert 0 < r.pred_to_gt < 0.03 and 0 < r.gt_to_pred < 0.03
    assert r.symmetric == pytest.approx(0.5 * (r.pred_to_gt + r.gt_to_pred))


def test_scaled_rotated_shifted_copy_is_near_zero_after_alignment():
    v, f = _teardrop()
    rot = Rotation.from_rotvec([0.25, 0.35, -0.2]).as_matrix()  # ~27 degrees
    moved = 2.5 * v @ rot.T + np.array([1.0, 2.0, 3.0])
    same = chamfer_distance(v, f, v, f, FAST).symmetric
    aligned = chamfer_distance(moved, f, v, f, FAST)
    unaligned = chamfer_distance(moved, f, v, f, ChamferProtocol(num_points=2000, icp=False))
    assert aligned.symmetric < 1.3 * same
    assert unaligned.symmetric > 2.5 * aligned.symmetric  # normalisation alone does not undo the rotation
    np.testing.assert_allclose(aligned.transform[:3, :3], rot.T, atol=0.05)  # ICP found the inverse rotation


def test_yaw_starts_recover_a_half_turn():
    v, f = _teardrop()
    turned = v @ Rotation.from_rotvec([0.0, math.pi, 0.0]).as_matrix().T
    one = chamfer_distance(turned, f, v, f, FAST)
    four = chamfer_distance(turned, f, v, f, ChamferProtocol(num_points=2000, yaw_starts=4))
    floor = chamfer_distance(v, f, v, f, FAST).symmetric
    assert four.symmetric < 1.3 * floor
    assert one.symmetric > 2 * four.symmetric  # ICP from the identity alone stays in the wrong basin


def test_different_shape_is_clearly_positive():
    v, f = _teardrop()
    box = trimesh.creation.box(extents=(1.0, 0.2, 1.5))
    sphere = trimesh.creation.icosphere(subdivisions=3)
    floor = chamfer_distance(v, f, v, f, FAST).symmetric
    for other in (box, sphere):
        r = chamfer_distance(other.vertices, other.faces, v, f, ChamferProtocol(num_points=2000, yaw_starts=4))
        assert r.symmetric > 2.5 * floor and r.pred_to_gt > 0.04


def test_torch_inputs_and_bad_meshes():
    torch = pytest.importorskip("torch")
    v, f = _teardrop()
    a = chamfer_distance(torch.as_tensor(v, dtype=torch.float32), torch.as_tensor(f), v, f, FAST)
    assert a.symmetric < 0.03
    with pytest.raises(ValueError, match="predicted vertices"):
        chamfer_distance(v[:, :2], f, v, f, FAST)
    with pytest.raises(ValueError, match="ground-truth faces"):
        chamfer_distance(v, f, v, f + len(v), FAST)
    with pytest.raises(ValueError, match="zero surface area"):
        chamfer_distance(np.zeros((3, 3)), np.array([[0, 1, 2]]), v, f, FAST)
    with pytest.raises(ValueError, match="num_points"):
        ChamferProtocol(num_points=0)
