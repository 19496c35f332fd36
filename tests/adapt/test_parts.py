"""Part correspondence: stripes, fill rule, DIS and track propagation, UV voting, the loss and its gradients."""

import cv2
import numpy as np
import pytest
import torch

from renderers.cameras import WeakPerspectiveCamera
from renderers.sampling import ndc_to_grid, ndc_to_pixel, pixel_to_ndc
from vmr.adapt.parts import (
    NO_PART,
    FlowPropagator,
    PartConfig,
    PartCorrespondence,
    TrackPropagator,
    fill_parts,
    painting_position,
    predicted_texels,
    propagate_parts,
    stripe_parts,
    texel_votes,
    vertex_parts,
    vertex_tracks,
)

torch.set_num_threads(1)


# ------------------------------------------------------------------ stripes and fill


def test_stripes_of_a_rectangle_are_exactly_equal_area_columns():
    mask = np.zeros((20, 70), bool)
    mask[5:15, 4:64] = True  # 60 columns of 10 pixels -> 10 columns a part
    lab = stripe_parts(mask, 6)
    assert (lab[~mask] == NO_PART).all()
    areas = [(lab == k).sum() for k in range(6)]
    assert areas == [100] * 6
    for k in range(6):
        assert (lab[5:15, 4 + 10 * k : 14 + 10 * k] == k).all()


def test_stripes_of_an_ellipse_are_vertical_and_near_equal_area():
    yy, xx = np.mgrid[:64, :80]
    mask = (xx - 37.3) ** 2 / 30**2 + (yy - 30) ** 2 / 12**2 <= 1
    lab = stripe_parts(mask, 6)
    n, biggest_column = mask.sum(), mask.sum(0).max()
    for k in range(6):
        assert abs((lab == k).sum() - n / 6) <= biggest_column
    for c in range(80):  # each column one part, parts non-decreasing left to right
        col = lab[mask[:, c], c]
        assert col.size == 0 or (col == col[0]).all()
    firsts = [lab[mask[:, c], c][0] for c in range(80) if mask[:, c].any()]
    assert firsts == sorted(firsts) and set(firsts) == set(range(6))
    assert (stripe_parts(np.zeros((4, 4), bool)) == NO_PART).all()


def test_fill_takes_the_nearest_label_inside_the_mask_only():
    mask = np.zeros((3, 12), bool)
    mask[1, :10] = True
    labels = np.full((3, 12), NO_PART, np.int16)
    labels[1, 1], labels[1, 8] = 0, 1
    labels[0, 5] = 2  # outside the mask: dropped, and it spreads to nothing
    labels[1, 11] = 3  # outside the mask too
    out = fill_parts(labels, mask)
    assert out[1, :10].tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]  # x=4: 3 from 0, 4 from 1; x=5 the other way
    assert (out[~mask] == NO_PART).all()
    assert (fill_parts(np.full((3, 12), NO_PART), mask) == NO_PART).all()
    with pytest.raises(ValueError, match="labels"):
        fill_parts(np.zeros((3, 12), np.float32), mask)


def test_painting_frame_is_the_middle_or_nearest_known():
    assert painting_position(7, [True] * 7) == 3
    assert painting_position(7, [True, True, True, False, True, True, True]) == 2
    assert painting_position(6, [True, True, True, False, False, True]) == 2
    with pytest.raises(ValueError, match="withheld"):
        painting_position(3, [False] * 3)


# ------------------------------------------------------------------ propagation


def _translating_video(n=7, size=64, step=(2, 1)):
    """A textured scene translating by ``step`` px a frame, and an ellipse mask moving with it."""
    rng = np.random.default_rng(0)
    big = cv2.GaussianBlur(rng.uniform(0, 255, (200, 200, 3)).astype(np.float32), (0, 0), 2)
    big = cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    yy, xx = np.mgrid[:size, :size]
    frames, masks, mid = [], [], n // 2
    for i in range(n):
        ox, oy = 40 - step[0] * i, 40 - step[1] * i
        frames.append(big[oy : oy + size, ox : ox + size])
        cx, cy = size / 2 + step[0] * (i - mid), size / 2 + step[1] * (i - mid)
        masks.append((xx - cx) ** 2 / 20**2 + (yy - cy) ** 2 / 12**2 <= 1)
    return np.stack(frames), np.stack(masks)


def _shifted(labels, dx, dy):
    return np.roll(np.roll(labels, dx, 1), dy, 0)


def _near_boundary(labels):
    """Pixels within one pixel of a change of label (dilation of the label edges)."""
    edge = np.zeros(labels.shape, bool)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[:, :-1] |= labels[:, 1:] != labels[:, :-1]
    edge[1:] |= labels[1:] != labels[:-1]
    edge[:-1] |= labels[1:] != labels[:-1]
    return cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0


def test_dis_propagates_stripes_of_a_translating_video_within_a_pixel_and_skips_withheld_frames():
    step = (2, 1)
    frames, masks = _translating_video(step=step)
    masks_seen = masks.copy()
    masks_seen[5] = False  # withheld: its mask must not be read (an empty one would end the chain)
    maps = propagate_parts(FlowPropagator(), frames, masks_seen, list(range(7)), withheld={5}, num_parts=6)
    painted = stripe_parts(masks[3], 6)
    assert (maps[3] == painted).all()
    assert (maps[5] == NO_PART).all()
    for i in (0, 1, 2, 4, 6):
        expect = _shifted(painted, step[0] * (i - 3), step[1] * (i - 3))
        wrong = (maps[i] != expect) & ~_near_boundary(expect)
        assert wrong.sum() == 0, f"frame {i}: {wrong.sum()} pixels off by more than a pixel"
        assert set(np.unique(maps[i][masks[i]])) == set(range(6))


def test_identity_flow_would_fail_the_translation_check():
    """The check above can fail: labels left in place disagree with the moved stripes."""
    frames, masks = _translating_video()
    painted = stripe_parts(masks[3], 6)
    stay = fill_parts(painted, masks[6])
    expect = _shifted(painted, 6, 3)
    assert ((stay != expect) & ~_near_boundary(expect)).sum() > 20


def test_forward_backward_check_drops_inconsistent_flow():
    frames, _ = _translating_video(n=2)
    prop = FlowPropagator()
    labels = np.zeros(frames.shape[1:3], np.int16)
    ok = prop.warp(frames[0], frames[1], 0, 1, labels)
    assert (ok[8:-8, 8:-8] == 0).all()  # a consistent translation passes inside the frame
    noise = np.random.default_rng(1).integers(0, 255, frames.shape[1:], dtype=np.uint8)
    bad = prop.warp(frames[0], noise, 0, 1, labels)
    assert (bad == NO_PART).mean() > 0.2  # unrelated images: much of the flow fails the check


def test_track_propagator_carries_labels_along_tracks():
    size, step = 16, (3, -2)
    rows, cols = np.mgrid[:size, :size]
    base = np.stack((cols.ravel(), rows.ravel()), 1).astype(float)  # a track at every pixel
    points = np.stack([base + np.multiply(step, i) for i in range(3)])
    visible = ((points >= 0) & (points < size)).all(-1)
    prop = TrackPropagator(points, visible)
    mask = np.zeros((size, size), bool)
    mask[4:12, 4:10] = True
    masks = np.stack([_shifted(mask, step[0] * (i - 1), step[1] * (i - 1)) for i in range(3)])
    frames = np.zeros((3, size, size, 3), np.uint8)
    maps = propagate_parts(prop, frames, masks, [0, 1, 2], num_parts=3)
    painted = stripe_parts(masks[1], 3)
    for i in (0, 2):
        assert (maps[i] == _shifted(painted, step[0] * (i - 1), step[1] * (i - 1))).all()
    with pytest.raises(ValueError, match="visible"):
        TrackPropagator(points, visible[:, :5])


# ------------------------------------------------------------------ UV voting


def _grid_at_pixel(col, row, size):
    ndc = pixel_to_ndc(torch.tensor([[float(col), float(row)]]), size)
    return ndc_to_grid(ndc, size)[0]


def test_texel_votes_and_vertex_rule_on_a_synthetic_flow():
    size, r = 12, 2
    part_map = torch.from_numpy(np.repeat(np.arange(4).repeat(3)[None], size, 0)).short()  # 4 stripes of 3 columns
    faces = torch.tensor([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]])  # vertex 6 is in no face
    t = r * r
    texels = torch.zeros(2, 4, t, 2)
    for f in range(4):  # every texel of face f looks at the middle of stripe f in both frames
        texels[:, f] = _grid_at_pixel(3 * f + 1, 6, size)
    texels[1, 0] = torch.tensor([3.0, 0.0])  # frame 1: face 0 looks outside the crop -> no vote
    visible = torch.ones(2, 4, t, dtype=torch.bool)
    visible[:, 3] = False  # face 3 never seen
    visible[0, 1, 0] = False  # one texel of face 1 hidden in frame 0
    maps = part_map[None].expand(2, -1, -1)
    votes = texel_votes(maps, texels, visible, 4)
    assert votes.shape == (4, t, 4)
    expect = torch.zeros(4, t, 4)
    expect[0, :, 0] = 1  # frame 0 only
    expect[1, :, 1] = 2
    expect[1, 0, 1] = 1
    expect[2, :, 2] = 2
    assert torch.equal(votes, expect)
    parts = vertex_parts(votes, faces, 7, r)
    # 0: face 0 only -> 0; 1: faces 0, 1 -> 1 (more votes); 2: faces 0, 1, 2 -> 1 or 2 by the weights;
    # 3: faces 1, 2, 3 (3 unseen); 4: faces 2, 3 -> 2; 5: face 3 only, unseen -> none; 6: no face -> none
    assert parts[0] == 0 and parts[1] == 1 and parts[4] == 2
    assert parts[5] == NO_PART and parts[6] == NO_PART
    from renderers.textures import texel_barycentrics

    w = texel_barycentrics(r)
    score3 = {1: float((w[:, 1] * votes[1, :, 1]).sum()), 2: float((w[:, 1] * votes[2, :, 2]).sum())}
    assert parts[3] == max(score3, key=score3.get)
    score2 = {0: float(w[:, 2].sum()), 1: float((w[:, 2] * votes[1, :, 1]).sum()), 2: float(2 * w[:, 0].sum())}
    assert parts[2] == max(score2, key=score2.get)


# ------------------------------------------------------------------ the loss


def _six_triangles(size=12):
    """Six separate triangles (18 vertices), face p's texels all looking at stripe p of a 12 x 12 mask."""
    faces = torch.arange(18).reshape(6, 3)
    mask = np.zeros((size, size), bool)
    mask[2:10, :] = True  # 8 rows x 12 columns: stripes of 2 columns
    r = 1
    texels = torch.zeros(1, 6, r * r, 2)
    for p in range(6):
        texels[0, p] = _grid_at_pixel(2 * p, 5, size)
    visible = torch.ones(1, 6, r * r, dtype=torch.bool)
    return faces, mask, texels, visible, r


def _on_parts(size=12):
    """(1, 18, 3) vertices whose identity-camera projection is a pixel centre inside their own stripe."""
    uv = torch.tensor([[2.0 * p + (c % 2), 3.0 + 2 * c] for p in range(6) for c in range(3)])
    xy = pixel_to_ndc(uv, size)
    return torch.cat((xy, torch.zeros(18, 1)), 1)[None]


def _identity_camera():
    return WeakPerspectiveCamera(torch.ones(1), torch.zeros(1, 2), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))


def _prepared(withheld=()):
    faces, mask, texels, visible, r = _six_triangles()
    pc = PartCorrespondence(faces, 18, r, TrackPropagator(np.zeros((3, 1, 2)), np.zeros((3, 1), bool)),
                            PartConfig(num_parts=6, max_points=1000))  # fmt: skip
    frames = np.zeros((1, 12, 12, 3), np.uint8)
    info = pc.prepare_window(frames, mask[None], [1], texels, visible, withheld)
    return pc, info


def test_loss_is_zero_on_the_parts_positive_off_them_with_gradients():
    pc, info = _prepared()
    assert info["paint_frame"] == 1 and info["frames_with_parts"] == [1]
    assert info["vertices_per_part"] == [3] * 6 and info["unassigned_vertices"] == 0
    assert torch.equal(pc.vertex_part, torch.arange(6).repeat_interleave(3))
    verts = _on_parts().requires_grad_(True)
    cam = _identity_camera()
    assert float(pc.loss(verts, cam, [1]).detach()) == pytest.approx(0.0, abs=1e-10)
    # one vertex of part 0 half an NDC unit left of the leftmost pixel centre: (0.5^2 / 3) / 6 parts
    moved = _on_parts()
    moved[0, 0, 0] = pixel_to_ndc(torch.tensor([0.0, 0.0]), 12)[0] - 0.5
    moved[0, 0, 1] = pixel_to_ndc(torch.tensor([0.0, 5.0]), 12)[1]
    moved.requires_grad_(True)
    loss = pc.loss(moved, cam, [1])
    assert float(loss.detach()) == pytest.approx(0.25 / 3 / 6, rel=1e-5)
    loss.backward()
    assert moved.grad[0, 0, 0] < 0 and torch.count_nonzero(moved.grad[0, 1:]) == 0  # pushed right, only it
    scale = torch.ones(1, requires_grad=True)
    wide = WeakPerspectiveCamera(scale * 1.5, torch.zeros(1, 2), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    loss2 = pc.loss(_on_parts(), wide, [1])
    assert float(loss2.detach()) > 0
    loss2.backward()
    assert scale.grad is not None and float(scale.grad.abs()) > 0


def test_withheld_and_unknown_frames_are_no_targets():
    pc, _ = _prepared()
    verts = (_on_parts() + 0.3).requires_grad_(True)
    zero = pc.loss(verts, _identity_camera(), [7])  # a frame of no window
    assert float(zero.detach()) == 0.0
    zero.backward()  # still attached to the graph
    with pytest.raises(ValueError, match="withheld"):
        _prepared(withheld={1})
    with pytest.raises(ValueError, match="frame_ids"):
        pc.loss(verts, _identity_camera(), [1, 1])


def test_prepare_window_with_a_callable_and_a_withheld_frame():
    faces, mask, texels, visible, r = _six_triangles()
    pc = PartCorrespondence(faces, 18, r, TrackPropagator(np.zeros((13, 1, 2)), np.zeros((13, 1), bool)))
    calls = []

    def source(positions):
        calls.append(list(positions))
        n = len(positions)
        return texels.expand(n, -1, -1, -1), visible.expand(n, -1, -1)

    frames = np.zeros((3, 12, 12, 3), np.uint8)
    masks = np.stack([mask] * 3)
    info = pc.prepare_window(frames, masks, [10, 11, 12], source, withheld=iter([10]))  # any iterable, read once
    assert info["paint_frame"] == 11
    # no tracks are visible: frame 12 gets nothing to fill from, frame 10 is withheld
    assert info["frames_with_parts"] == [11] and calls == [[1]]
    assert (pc.part_maps[0] == NO_PART).all() and (pc.part_maps[2] == NO_PART).all()
    assert float(pc.loss(_on_parts(), _identity_camera(), [11])) == pytest.approx(0.0, abs=1e-10)
    with pytest.raises(ValueError, match="visible"):
        pc.prepare_window(frames, masks, [10, 11, 12], source, visible, withheld={10})
    with pytest.raises(TypeError, match="propagator"):
        PartCorrespondence(faces, 18, r, object())


# ------------------------------------------------------------------ tracks and the real model


def test_vertex_tracks_see_the_front_of_a_sphere_and_not_its_back():
    from vmr.model.template import icosphere_template

    tpl = icosphere_template(2)
    verts = tpl.vertices.float()[None] * 0.8
    cam = _identity_camera()
    points, visible = vertex_tracks(verts, tpl.faces, cam, 32)
    z = verts[0, :, 2].numpy()  # identity camera: +z faces the viewer
    assert visible[0][z > 0.3].all() and not visible[0][z < -0.3].any()
    expect = cam.transform(verts)[0, :, :2]
    np.testing.assert_allclose(points[0], ndc_to_pixel(expect, 32).numpy(), atol=1e-5)


def test_prepare_window_and_loss_with_a_real_model_reach_its_parameters():
    from tests.model.tiny import TINY_IMAGE_SIZE, tiny_model
    from vmr.model.objective import Objective, ObjectiveConfig

    model = tiny_model()
    size = TINY_IMAGE_SIZE
    objective = Objective(ObjectiveConfig(renderer="torch"), model, size)
    images = torch.rand(3, 3, size, size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        rec = model(images)
        masks = (objective.silhouette(rec, model.faces) > 0.5).numpy()
    points, visible = vertex_tracks(rec.verts, model.faces, rec.camera, size)
    pc = PartCorrespondence.for_model(model, TrackPropagator(points, visible))
    texels, seen = predicted_texels(model, objective, images)
    assert texels.shape == rec.texels.shape and seen.shape == rec.texels.shape[:3] and seen.dtype == torch.bool
    frames = (images.permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8)
    info = pc.prepare_window(frames, masks, [0, 1, 2], texels, seen)
    assert info["frames_with_parts"] == [0, 1, 2] and sum(info["vertices_per_part"]) > 0
    assert (pc.part_maps[masks] >= 0).all() and (pc.part_maps[~masks] == NO_PART).all()
    rec = model(images)
    loss = pc.loss(rec.verts, rec.camera, [0, 1, 2])
    assert torch.isfinite(loss) and float(loss.detach()) > 0
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads) and any(float(g.abs().sum()) > 0 for g in grads)
