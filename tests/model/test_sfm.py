"""Orthographic SfM on synthetic rigid keypoints: cameras up to the gauge, mirrored copies, canonical alignment."""

import math

import numpy as np
import pytest
import torch
import trimesh

from renderers.cameras import WeakPerspectiveCamera, axis_angle_to_quaternion, quaternion_multiply, weak_perspective
from vmr.data.keypoints import KEYPOINT_NAMES, flip_permutation
from vmr.model import sfm

NAMES = KEYPOINT_NAMES["bird"]
FLIP = flip_permutation("bird")
REFLECT_DEPTH = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))


def bird_shape(gen: torch.Generator) -> torch.Tensor:
    """(K, 3) random left-right symmetric keypoints in the canonical frame: left at +x, the beak at +z
    level with the tail (so tail -> beak is exactly +z), the back above the belly."""
    x = torch.randn(len(NAMES), 3, generator=gen, dtype=torch.float64) * 0.5
    idx = {n: i for i, n in enumerate(NAMES)}
    for i, n in enumerate(NAMES):
        if n.startswith("left_"):
            x[i, 0] = x[i, 0].abs() + 0.1
            x[idx["right_" + n[5:]]] = x[i] * x.new_tensor([-1.0, 1.0, 1.0])
        elif not n.startswith("right_"):
            x[i, 0] = 0.0
    x[idx["beak"]] = x.new_tensor([0.0, 0.2, 0.9])
    x[idx["tail"]] = x.new_tensor([0.0, 0.2, -0.8])
    x[idx["back"], 1], x[idx["belly"], 1] = 0.5, -0.4
    return x


def random_views(shape: torch.Tensor, n: int, gen: torch.Generator, hidden: float = 0.3, noise: float = 0.0):
    """Weak-perspective images of a rigid shape: (camera, keypoints (n, K, 2) NDC, visible (n, K))."""
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    s = 0.5 + torch.rand(n, generator=gen, dtype=torch.float64)
    t = (torch.rand(n, 2, generator=gen, dtype=torch.float64) - 0.5) * 0.4
    kp = weak_perspective(shape[None].expand(n, -1, 3), s, t, q)[..., :2]
    kp = kp + noise * torch.randn(kp.shape, generator=gen, dtype=torch.float64)
    visible = torch.rand(n, shape.shape[0], generator=gen) > hidden
    return WeakPerspectiveCamera(s, t, q), kp, visible


def gauge_free_errors(result: sfm.SfmResult, reference) -> sfm.CameraErrors:
    """Errors after the best global rotation and scale, for the better of the two depth reflections."""
    candidates = (result, sfm.transform_result(result, REFLECT_DEPTH, aligned=False))
    return min((sfm.camera_errors(r.camera, reference, align=True, mask=r.valid) for r in candidates),
               key=lambda e: e.median_rotation_deg)  # fmt: skip


def test_recovers_cameras_up_to_gauge_with_missing_entries():
    gen = torch.Generator().manual_seed(1)
    shape = torch.randn(14, 3, generator=gen, dtype=torch.float64) * 0.5  # any rigid shape, no symmetry
    ref, kp, visible = random_views(shape, 150, gen, hidden=0.35)
    kp[~visible] = float("nan")  # hidden entries are never read
    result = sfm.orthographic_sfm(kp, visible)
    assert not result.aligned
    err = gauge_free_errors(result, ref)
    valid = result.valid
    assert bool(valid.all()) == bool((visible.sum(1) >= 4).all())
    assert float(err.rotation_deg[valid].max()) < 1.0
    assert torch.allclose(err.scale_ratio[valid], torch.ones(int(valid.sum()), dtype=torch.float64), atol=1e-4)
    assert result.residual < 1e-6
    # the recovered shape is the true one up to the same similarity (gauge)
    centred = shape - shape.mean(0)
    assert float(result.keypoints.norm(dim=1).max()) == pytest.approx(1.0)
    ratio = torch.linalg.svdvals(result.keypoints.T @ result.keypoints) / torch.linalg.svdvals(centred.T @ centred)
    assert float(ratio.max() / ratio.min()) == pytest.approx(1.0, abs=1e-6)


def test_images_with_too_few_keypoints_are_left_out():
    gen = torch.Generator().manual_seed(2)
    shape = torch.randn(10, 3, generator=gen, dtype=torch.float64)
    ref, kp, visible = random_views(shape, 60, gen, hidden=0.2)
    visible[:5] = False
    visible[:5, :3] = True  # 3 < min_visible = 4
    visible[5:, :4] = True
    result = sfm.orthographic_sfm(kp, visible)
    assert result.valid.tolist() == [False] * 5 + [True] * 55
    assert torch.allclose(result.camera.quaternion[:5], torch.tensor([1.0, 0, 0, 0], dtype=torch.float64).expand(5, 4))
    assert float(gauge_free_errors(result, ref).rotation_deg[5:].max()) < 1.0


def test_mirrored_copies_formula():
    gen = torch.Generator().manual_seed(3)
    kp = torch.randn(4, len(NAMES), 2, generator=gen, dtype=torch.float64)
    vis = torch.rand(4, len(NAMES), generator=gen) > 0.5
    both, both_vis = sfm.mirrored_copies(kp, vis, FLIP)
    assert both.shape == (8, len(NAMES), 2)
    for k in range(len(NAMES)):
        assert torch.equal(both[4:, k, 0], -kp[:, FLIP[k], 0])
        assert torch.equal(both[4:, k, 1], kp[:, FLIP[k], 1])
        assert torch.equal(both_vis[4:, k], vis[:, FLIP[k]])
    assert torch.equal(both[:4], kp) and torch.equal(both_vis[:4], vis)


def test_recovers_cameras_with_mirrored_copies():
    gen = torch.Generator().manual_seed(4)
    shape = bird_shape(gen)
    ref, kp, visible = random_views(shape, 120, gen, hidden=0.35)
    result = sfm.orthographic_sfm(kp, visible, flip_permutation=FLIP)
    err = gauge_free_errors(result, ref)
    assert result.camera.scale.shape == (120,)  # cameras of the input images only, not of their copies
    assert float(err.rotation_deg[result.valid].max()) < 1.0
    assert result.residual < 1e-6


@pytest.mark.parametrize("mirror", [False, True])
def test_alignment_gives_the_canonical_frame(mirror):
    """Aligned automatically, the cameras are the true ones without any gauge fitting."""
    gen = torch.Generator().manual_seed(5)
    shape = bird_shape(gen)
    ref, kp, visible = random_views(shape, 100, gen, hidden=0.3)
    result = sfm.structure_from_motion(kp, visible, NAMES, "bird", flip_permutation=FLIP if mirror else None)
    assert result.aligned
    err = sfm.camera_errors(result.camera, ref, mask=result.valid)
    assert float(err.rotation_deg[result.valid].max()) < 1.0
    centred = shape - shape.mean(0)
    expected = centred / centred.norm(dim=1).max()
    assert torch.allclose(result.keypoints, expected, atol=1e-5)
    # the two depth-reflected solutions align to the same frame (the back-above-belly rule picks one)
    flipped = sfm.transform_result(result, REFLECT_DEPTH, aligned=False)
    again = sfm.align_to_canonical(flipped, NAMES, "bird")
    assert torch.allclose(again.keypoints, result.keypoints, atol=1e-9)
    assert float(sfm.camera_errors(again.camera, ref, mask=result.valid).rotation_deg[result.valid].max()) < 1.0


def test_alignment_rules_per_category():
    for category, names in KEYPOINT_NAMES.items():
        rule = sfm.ALIGNMENT_RULES[category]
        assert {rule.head, rule.tail, rule.back, rule.belly} <= set(names)
        assert len(sfm.left_right_pairs(names)) >= 2


def test_quadruped_alignment():
    names = KEYPOINT_NAMES["quadruped"]
    gen = torch.Generator().manual_seed(6)
    rule = sfm.ALIGNMENT_RULES["quadruped"]
    pts = torch.randn(len(names), 3, generator=gen, dtype=torch.float64)
    for left, right in sfm.left_right_pairs(names):
        pts[right] = pts[left] * pts.new_tensor([-1.0, 1.0, 1.0])
        pts[left, 0] = pts[left, 0].abs() + 0.1
        pts[right, 0] = -pts[left, 0]
    pts[names.index(rule.head)] = pts.new_tensor([0.0, 0.3, 1.0])
    pts[names.index(rule.tail)] = pts.new_tensor([0.0, 0.3, -1.0])
    pts[names.index(rule.back), 1], pts[names.index(rule.belly), 1] = 0.6, -0.2
    rot = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64)).Q
    for t in (rot, rot @ torch.diag(pts.new_tensor([1.0, 1.0, -1.0]))):  # a rotation and a reflection
        aligned = sfm.canonical_transform(pts @ t.T, names, rule) @ t
        assert torch.allclose(aligned, torch.eye(3, dtype=torch.float64), atol=1e-9)


def test_noise():
    gen = torch.Generator().manual_seed(7)
    shape = bird_shape(gen)
    sigma = 0.01  # NDC per coordinate; the shape spans about 2 units at scale 0.5-1.5
    ref, kp, visible = random_views(shape, 200, gen, hidden=0.3, noise=sigma)
    result = sfm.structure_from_motion(kp.float(), visible, NAMES, "bird", flip_permutation=FLIP)
    assert result.camera.quaternion.dtype == torch.float32
    err = sfm.camera_errors(result.camera, ref, mask=result.valid)
    assert err.median_rotation_deg < 2.0
    # the fit explains the data down to the noise: the RMS 2-D error is about sigma * sqrt(2) (less the
    # fitted degrees of freedom), not above it
    assert 0.7 * sigma * math.sqrt(2) < result.residual < 1.1 * sigma * math.sqrt(2)
    unrefined = sfm.structure_from_motion(kp.float(), visible, NAMES, "bird", flip_permutation=FLIP,
                                          settings=sfm.SfmSettings(refine_iterations=0))  # fmt: skip
    assert result.residual < unrefined.residual  # the weak-perspective refinement helps


def test_camera_errors_known_rotation():
    gen = torch.Generator().manual_seed(8)
    n = 20
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    s, t = torch.rand(n, dtype=torch.float64) + 0.5, torch.zeros(n, 2, dtype=torch.float64)
    ref = WeakPerspectiveCamera(s, t, q)
    axis = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    turned = quaternion_multiply(axis_angle_to_quaternion(axis, torch.full((n,), math.radians(10.0), dtype=torch.float64)), q)
    err = sfm.camera_errors(WeakPerspectiveCamera(2 * s, t + 0.1, turned), ref)
    assert torch.allclose(err.rotation_deg, torch.full((n,), 10.0, dtype=torch.float64), atol=1e-6)
    assert err.median_rotation_deg == pytest.approx(10.0)
    assert torch.allclose(err.scale_ratio, torch.full((n,), 2.0, dtype=torch.float64))
    assert torch.allclose(err.translation, torch.full((n,), 0.1 * math.sqrt(2), dtype=torch.float64))
    # a global rotation of every camera (R G^T) is removed by align=True, not otherwise
    g = axis_angle_to_quaternion(torch.tensor([[0.3, -1.0, 0.5]], dtype=torch.float64),
                                 torch.tensor([1.0], dtype=torch.float64)).expand(n, 4)  # fmt: skip
    moved = WeakPerspectiveCamera(s * 3, t, quaternion_multiply(q, g))
    assert sfm.camera_errors(moved, ref).median_rotation_deg > 10
    aligned = sfm.camera_errors(moved, ref, align=True)
    assert float(aligned.rotation_deg.max()) < 1e-5
    assert torch.allclose(aligned.scale_ratio, torch.ones(n, dtype=torch.float64))


def icosphere(level: int = 3) -> torch.Tensor:
    return torch.from_numpy(np.asarray(trimesh.creation.icosphere(subdivisions=level).vertices))


def test_template_on_hull():
    from scipy.spatial import ConvexHull

    gen = torch.Generator().manual_seed(9)
    kp = bird_shape(gen)
    kp = kp + torch.tensor([0.05, 0.0, 0.0], dtype=torch.float64)  # slightly asymmetric, as SfM output is
    sphere = icosphere()
    verts = sfm.template_on_hull(sphere, kp)
    assert verts.shape == sphere.shape and verts.dtype == sphere.dtype
    both = torch.cat((kp, kp * kp.new_tensor([-1.0, 1.0, 1.0])))
    eq = torch.from_numpy(ConvexHull(both.numpy()).equations)
    signed = verts @ eq[:, :3].T + eq[:, 3]  # (V, H), <= 0 inside
    assert float(signed.max(dim=1).values.abs().max()) < 1e-9  # every vertex on the hull's boundary
    mirrored = verts * verts.new_tensor([-1.0, 1.0, 1.0])
    gap = torch.cdist(mirrored, verts, compute_mode="donot_use_mm_for_euclid_dist").min(dim=1).values
    assert float(gap.max()) < 1e-9  # symmetric
    # each vertex moved along its own direction from the hull's centre (mean of the hull's vertices)
    centre = both[ConvexHull(both.numpy()).vertices].mean(0)
    assert abs(float(centre[0])) < 1e-9
    d = torch.nn.functional.normalize(verts - centre, dim=1)
    assert float((d * torch.nn.functional.normalize(sphere, dim=1)).sum(1).min()) > 1 - 1e-9
    box = sfm.template_on_hull(sphere, kp, mode="box")
    assert torch.allclose(box.min(0).values, both.min(0).values) and torch.allclose(box.max(0).values, both.max(0).values)


def test_template_on_hull_errors():
    sphere = icosphere(1)
    flat = torch.randn(10, 3, dtype=torch.float64) * torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64)
    with pytest.raises(ValueError, match="span no volume"):
        sfm.template_on_hull(sphere, flat, symmetric=False)
    with pytest.raises(ValueError, match="mode"):
        sfm.template_on_hull(sphere, torch.randn(10, 3, dtype=torch.float64), mode="ellipse")


def test_input_errors():
    gen = torch.Generator().manual_seed(10)
    ref, kp, visible = random_views(bird_shape(gen), 30, gen)
    with pytest.raises(ValueError, match="visible"):
        sfm.orthographic_sfm(kp, visible[:, :5])
    with pytest.raises(TypeError, match="keypoints"):
        sfm.orthographic_sfm(kp.tolist(), visible)
    with pytest.raises(ValueError, match="at least 4 keypoints"):
        sfm.orthographic_sfm(kp[:, :3], visible[:, :3])
    with pytest.raises(ValueError, match="at least 2"):
        sfm.orthographic_sfm(kp, torch.zeros_like(visible))
    hidden = visible.clone()
    hidden[:, 3] = False
    with pytest.raises(ValueError, match=r"keypoint\(s\) \[3\]"):
        sfm.orthographic_sfm(kp, hidden)
    bad = kp.clone()
    bad[visible] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        sfm.orthographic_sfm(bad, visible)
    with pytest.raises(ValueError, match="involution"):
        sfm.orthographic_sfm(kp, visible, flip_permutation=np.roll(np.arange(len(NAMES)), 1))
    with pytest.raises(ValueError, match="no alignment rule"):
        sfm.structure_from_motion(kp, visible, NAMES, "fish")
    names = ["tail_feathers" if n == "tail" else n for n in NAMES]
    with pytest.raises(ValueError, match=r"needs keypoints \['tail'\]"):
        sfm.structure_from_motion(kp, visible, names, "bird")
    no_pairs = [n.replace("left_", "l_").replace("right_", "r_") for n in NAMES]
    with pytest.raises(ValueError, match="left_"):
        sfm.structure_from_motion(kp, visible, no_pairs, "bird")
    with pytest.raises(ValueError, match="min_visible"):
        sfm.SfmSettings(min_visible=2)
