"""Cameras are not mirrored: on trimesh's icosphere, the faces that face the camera are CCW on screen."""

import math

import pytest
import torch
import trimesh

import renderers
from renderers import cameras as C


def _sphere():
    m = trimesh.creation.icosphere(subdivisions=2)
    return m, torch.tensor(m.vertices, dtype=torch.float64), torch.tensor(m.faces)


def _screen_ccw(p, faces):
    fv = p[faces]
    return ((fv[:, 1, 0] - fv[:, 0, 0]) * (fv[:, 2, 1] - fv[:, 0, 1])
            - (fv[:, 2, 0] - fv[:, 0, 0]) * (fv[:, 1, 1] - fv[:, 0, 1])) > 0  # fmt: skip


@pytest.mark.parametrize("az, el", [(0.0, 0.0), (0.7, 0.3), (2.5, -0.6), (-1.2, 1.1)])
def test_weak_perspective_not_mirrored(az, el):
    m, v, f = _sphere()
    q = C.view_quaternion(torch.tensor([az], dtype=torch.float64), torch.tensor([el], dtype=torch.float64))
    p = C.weak_perspective(v[None], torch.tensor([0.8], dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64),
                           q, z_offset=5.0)[0]  # fmt: skip
    # a face faces the camera when its outward normal points toward smaller depth (toward the viewer)
    rot = C.quaternion_to_matrix(q)[0]
    n_cam = torch.tensor(m.face_normals, dtype=torch.float64) @ rot.T
    facing = n_cam[:, 2] > 1e-9  # camera looks along -z: normals with +z face it
    assert torch.equal(_screen_ccw(p, f)[facing], torch.ones(int(facing.sum()), dtype=torch.bool))
    assert not _screen_ccw(p, f)[n_cam[:, 2] < -1e-9].any()


@pytest.mark.parametrize("eye", [(0.0, 0.0, 4.0), (3.0, 1.5, -2.0), (-2.0, -3.0, 1.0)])
def test_perspective_not_mirrored(eye):
    m, v, f = _sphere()
    eye_t = torch.tensor([eye], dtype=torch.float64)
    cam = C.PerspectiveCamera.look_at(eye_t, torch.zeros(1, 3, dtype=torch.float64), 40.0, (32, 48))
    p = cam.transform(v[None])[0]
    centres = torch.tensor(m.triangles_center, dtype=torch.float64)
    normals = torch.tensor(m.face_normals, dtype=torch.float64)
    facing = ((eye_t - centres) * normals).sum(-1)
    ccw = _screen_ccw(p, f)
    assert ccw[facing > 1e-9].all() and not ccw[facing < -1e-9].any()
    assert (p[:, 2] > 0).all()


def test_perspective_projects_principal_point_to_image_centre():
    cam = C.PerspectiveCamera.look_at(torch.tensor([[0.0, 0.0, 5.0]]), torch.zeros(1, 3), 60.0, (31, 41))
    uv = C.project_points(torch.zeros(1, 1, 3), cam, (31, 41))
    torch.testing.assert_close(uv, torch.tensor([[[20.0, 15.0]]]))
    ndc = cam.transform(torch.zeros(1, 1, 3))
    torch.testing.assert_close(ndc, torch.tensor([[[0.0, 0.0, 5.0]]]))


def test_quaternion_round_trip():
    q = torch.nn.functional.normalize(torch.randn(50, 4, dtype=torch.float64), dim=-1)
    q = torch.where(q[:, :1] < 0, -q, q)
    torch.testing.assert_close(C.matrix_to_quaternion(C.quaternion_to_matrix(q)), q)
    r = C.quaternion_to_matrix(q)
    torch.testing.assert_close(r @ r.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3))


def test_weak_perspective_depth_within_near_far():
    _, v, _ = _sphere()
    q = C.view_quaternion(torch.tensor([1.0]), torch.tensor([0.5]))
    p = C.weak_perspective(v[None].float(), torch.ones(1), torch.zeros(1, 2), q)
    s = renderers.RasterSettings()
    assert float(p[..., 2].min()) > s.near and float(p[..., 2].max()) < s.far


def test_camera_shape_errors():
    with pytest.raises(ValueError, match="quaternion"):
        C.weak_perspective(torch.rand(2, 5, 3), torch.ones(2), torch.zeros(2, 2), torch.rand(2, 3))
    with pytest.raises(ValueError, match="parallel"):
        C.look_at(torch.tensor([[0.0, 3.0, 0.0]]), torch.zeros(1, 3))
    assert math.isfinite(float(C.intrinsics_from_fov(30, (10, 10))[0, 0, 0]))


# ---------------------------------------------------------------------------------------------
# the camera protocol: batches, to(), indexing

F64 = torch.float64


def _weak(n, dtype=F64, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.nn.functional.normalize(torch.randn(n, 4, generator=g, dtype=dtype), dim=-1)
    return C.WeakPerspectiveCamera(0.5 + torch.rand(n, generator=g, dtype=dtype),
                                   0.2 * torch.randn(n, 2, generator=g, dtype=dtype), q, z_offset=6.0)  # fmt: skip


def _persp(n, dtype=F64, image_size=(24, 40)):
    eye = C.orbit_eyes(n, 4.0, 25.0, dtype=dtype) + torch.tensor([0.1, -0.2, 0.3], dtype=dtype)
    return C.PerspectiveCamera.look_at(eye, torch.zeros(n, 3, dtype=dtype), 50.0, image_size)


@pytest.mark.parametrize("make", [_weak, _persp], ids=["weak", "perspective"])
def test_single_camera_broadcasts_over_meshes_and_one_mesh_over_cameras(make):
    pts = torch.randn(3, 20, 3, dtype=F64)
    one, many = make(1), make(3)
    out = one.transform(pts)
    assert out.shape == (3, 20, 3)
    for b in range(3):
        torch.testing.assert_close(out[b : b + 1], one.transform(pts[b : b + 1]), rtol=0, atol=0)
    out = many.transform(pts[:1])
    for b in range(3):
        torch.testing.assert_close(out[b : b + 1], many[b].transform(pts[:1]), rtol=0, atol=0)
    with pytest.raises(ValueError, match="batch 2 does not match the camera's batch 3"):
        many.transform(pts[:2])


@pytest.mark.parametrize("make", [_weak, _persp], ids=["weak", "perspective"])
def test_camera_len_getitem_to(make):
    cam = make(4)
    assert isinstance(cam, C.Camera) and len(cam) == 4 and cam.dtype == F64 and cam.device.type == "cpu"
    pts = torch.randn(4, 7, 3, dtype=F64)
    full = cam.transform(pts)
    assert len(cam[2]) == 1 and len(cam[-1]) == 1 and len(cam[1:3]) == 2
    torch.testing.assert_close(cam[-1].transform(pts[3:]), full[3:], rtol=0, atol=0)
    torch.testing.assert_close(cam[torch.tensor([3, 0])].transform(pts[[3, 0]]), full[[3, 0]], rtol=0, atol=0)
    with pytest.raises(IndexError, match="out of range"):
        cam[4]
    f32 = cam.to(torch.float32)
    assert f32.dtype == torch.float32 and type(f32) is type(cam) and len(f32) == 4
    torch.testing.assert_close(f32.transform(pts.float()), full.float(), rtol=1e-5, atol=1e-4)
    assert cam.to("cpu").device.type == "cpu"


def test_camera_fields_are_validated():
    with pytest.raises(ValueError, match="WeakPerspectiveCamera.translation"):
        C.WeakPerspectiveCamera(torch.ones(2), torch.zeros(3, 2), torch.ones(2, 4))
    with pytest.raises(TypeError, match="WeakPerspectiveCamera.quaternion: dtype torch.float32 differs"):
        C.WeakPerspectiveCamera(torch.ones(2, dtype=F64), torch.zeros(2, 2, dtype=F64), torch.ones(2, 4))
    with pytest.raises(ValueError, match=r"PerspectiveCamera.R: expected shape \(C, 3, 3\) with C=2"):
        C.PerspectiveCamera(torch.eye(3).expand(2, 3, 3), torch.eye(3)[None], torch.zeros(1, 3), (8, 8))
    assert C.WeakPerspectiveCamera(torch.ones(2, 1), torch.zeros(2, 2), torch.ones(2, 4)).scale.shape == (2,)


def test_dtype_mismatch_names_points_and_camera():
    cam = _weak(1, torch.float32)
    with pytest.raises(TypeError, match=r"points: dtype torch.float64 differs from the camera's \w+ \(torch.float32\)"):
        cam.transform(torch.zeros(1, 3, 3, dtype=F64))
    with pytest.raises(TypeError, match=r"points: dtype torch.float64 differs from the camera's K"):
        _persp(1, torch.float32).transform(torch.zeros(1, 3, 3, dtype=F64))


def test_look_at_names_unbatched_eye():
    with pytest.raises(ValueError, match=r"eye must have shape \(B, 3\), got \(3,\).*eye\[None\]"):
        C.look_at(torch.tensor([0.0, 0.0, 4.0]), torch.zeros(1, 3))
    with pytest.raises(ValueError, match=r"at must have shape \(B, 3\)"):
        C.look_at(torch.tensor([[0.0, 0.0, 4.0]]), torch.zeros(3))
    with pytest.raises(TypeError, match="at has dtype torch.float64 but eye has torch.float32"):
        C.look_at(torch.tensor([[0.0, 0.0, 4.0]]), torch.zeros(1, 3, dtype=F64))
    # a batch-1 target broadcasts; the fallback replaces a parallel up only where it is parallel
    eye = torch.tensor([[0.0, 3.0, 0.0], [0.0, 0.0, 3.0]])
    R, t = C.look_at(eye, torch.zeros(1, 3), fallback_up=torch.tensor([[0.0, 0.0, 1.0]]))
    torch.testing.assert_close(R[1], C.look_at(eye[1:], torch.zeros(1, 3))[0][0])
    torch.testing.assert_close(R @ eye.unsqueeze(-1), -t.unsqueeze(-1))
    torch.testing.assert_close(R[0] @ R[0].T, torch.eye(3))


# ---------------------------------------------------------------------------------------------
# weak perspective: the network head's vector, the depth convention, OpenCV conversion


def test_from_vector_layout_round_trip_and_gradient():
    vec = torch.tensor([[0.7, 0.1, -0.2, 0.9, 0.1, -0.3, 0.2], [1.3, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0]], dtype=F64,
                       requires_grad=True)  # fmt: skip
    cam = C.WeakPerspectiveCamera.from_vector(vec, z_offset=7.0)
    pts = torch.randn(2, 9, 3, dtype=F64)
    want = C.weak_perspective(pts, vec[:, 0], vec[:, 1:3], vec[:, 3:], z_offset=7.0)
    torch.testing.assert_close(cam.transform(pts), want, rtol=0, atol=0)
    assert torch.equal(cam.to_vector(), vec)
    cam.transform(pts).sum().backward()
    assert vec.grad is not None and bool((vec.grad[:, :3] != 0).all())
    with pytest.raises(ValueError, match=r"cam: expected shape \(C, 7\)"):
        C.WeakPerspectiveCamera.from_vector(torch.zeros(2, 6))


def test_weak_perspective_depth_is_unscaled_and_grows_away_from_the_viewer():
    """depth = z_offset - (R p)_z whatever the scale (CMR's would be s (R p)_z + offset)."""
    pts = torch.randn(1, 30, 3, dtype=F64)
    q = C.view_quaternion(torch.tensor([0.4], dtype=F64), torch.tensor([0.2], dtype=F64))
    rot = C.quaternion_to_matrix(q)[0]
    for s in (0.5, 2.0):
        out = C.WeakPerspectiveCamera(torch.tensor([s], dtype=F64), torch.zeros(1, 2, dtype=F64), q, 5.0).transform(pts)
        torch.testing.assert_close(out[0, :, 2], 5.0 - (pts[0] @ rot.T)[:, 2])
        torch.testing.assert_close(out[0, :, :2], s * (pts[0] @ rot.T)[:, :2])


@pytest.mark.parametrize("image_size", [(64, 64), (48, 80), (90, 60)])
def test_from_opencv_matches_the_pinhole_in_the_plane_of_the_centre(image_size):
    h, w = image_size
    eye = torch.tensor([[1.5, 1.0, 5.0]], dtype=F64)
    centre = torch.tensor([[0.1, -0.2, 0.05]], dtype=F64)
    R, t = C.look_at(eye, centre + 0.3)
    K = C.intrinsics_from_fov(35.0, image_size, dtype=F64)
    K[0, 0, 2] += 2.5
    K[0, 1, 2] -= 1.5
    persp = C.PerspectiveCamera(K, R, t, image_size)
    weak = C.WeakPerspectiveCamera.from_opencv(K, R, t, image_size, centre)
    # points at the centre's depth: perspective is exactly affine there, so the two agree
    z0 = C.pinhole(centre[:, None], K, R, t)[0, 0, 2]
    offsets = torch.randn(20, 2, dtype=F64)
    in_plane = centre + offsets @ R[0, :2]  # moved along the camera's x and y axes only
    torch.testing.assert_close(C.pinhole(in_plane[None], K, R, t)[0, :, 2], z0.expand(20))
    torch.testing.assert_close(weak.transform(in_plane[None])[..., :2], persp.transform(in_plane[None])[..., :2])
    # depth: the camera's depth shifted by z_offset - t_z
    pts = torch.randn(1, 10, 3, dtype=F64)
    torch.testing.assert_close(weak.transform(pts)[..., 2], persp.transform(pts)[..., 2] - t[0, 2] + weak.z_offset)
    with pytest.raises(ValueError, match="fx == fy"):
        C.WeakPerspectiveCamera.from_opencv(K * torch.tensor([1.0, 1.1, 1.0], dtype=F64)[:, None], R, t, image_size,
                                            centre)  # fmt: skip


def test_project_points_takes_the_image_size_from_the_camera():
    cam = _persp(2, image_size=(24, 40))
    pts = torch.randn(2, 5, 3, dtype=F64)
    torch.testing.assert_close(C.project_points(pts, cam), C.project_points(pts, cam, (24, 40)), rtol=0, atol=0)
    torch.testing.assert_close(C.project_points(pts, cam)[..., :2], C.pinhole(pts, cam.K, cam.R, cam.t)[..., :2])
    with pytest.raises(ValueError, match="differs from the camera's"):
        C.project_points(pts, cam, (40, 24))
    with pytest.raises(ValueError, match="image_size is required for a WeakPerspectiveCamera"):
        C.project_points(pts, _weak(2))
    assert C.project_points(pts, _weak(2), 32).shape == (2, 5, 2)


# ---------------------------------------------------------------------------------------------
# mirror (flip augmentation) and the keypoint permutation

_D = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=F64))


def test_weak_mirror_negates_x_bit_for_bit_and_is_an_involution():
    cam = _weak(3)
    _, v, f = _sphere()
    v = v[None].expand(3, -1, -1) * torch.tensor([1.0, 0.7, 1.3], dtype=F64) + 0.1 * torch.randn(3, len(v), 3,
                                                                                                    dtype=F64)  # fmt: skip
    mv, mf = C.mirror_mesh(v, f)
    assert torch.equal(mf, f[:, [0, 2, 1]]) and torch.equal(mv[..., 0], -v[..., 0])
    a, b = cam.transform(v), cam.mirror().transform(mv)
    assert torch.equal(b[..., 0], -a[..., 0]) and torch.equal(b[..., 1:], a[..., 1:])
    torch.testing.assert_close(C.quaternion_to_matrix(cam.mirror().quaternion), _D @ C.quaternion_to_matrix(cam.quaternion) @ _D)
    assert torch.equal(cam.mirror().mirror().to_vector(), cam.to_vector())


def test_perspective_mirror_negates_x_and_is_an_involution():
    cam = _persp(3)
    pts = torch.randn(3, 40, 3, dtype=F64)
    a = cam.transform(pts)
    b = cam.mirror().transform(pts @ _D)
    torch.testing.assert_close(b[..., 0], -a[..., 0], rtol=0, atol=1e-12)
    torch.testing.assert_close(b[..., 1:], a[..., 1:], rtol=0, atol=1e-12)
    uv, uv_m = C.project_points(pts, cam), C.project_points(pts @ _D, cam.mirror())
    torch.testing.assert_close(uv_m[..., 0], 40 - 1 - uv[..., 0], rtol=0, atol=1e-9)
    twice = cam.mirror().mirror()
    for name in ("K", "R", "t"):
        torch.testing.assert_close(getattr(twice, name), getattr(cam, name), rtol=0, atol=0)


@pytest.mark.parametrize("make", [_weak, _persp], ids=["weak", "perspective"])
def test_mirror_keypoints_with_the_flip_permutation(make):
    """Keypoints of a left/right symmetric animal: P[k] = D P[p[k]]. The flipped image shows the same
    (symmetric) animal through cam.mirror(), so its keypoint k is the mirror of the original's p[k]."""
    left = torch.tensor([[0.5, 0.2, 0.3], [0.8, -0.1, -0.4]], dtype=F64)
    mid = torch.tensor([[0.0, 0.4, 0.9]], dtype=F64)
    P = torch.cat((left, mid, left @ _D))  # left eye, left foot, beak, right eye, right foot
    p = torch.tensor([3, 4, 2, 0, 1])
    torch.testing.assert_close(P, P[p] @ _D, rtol=0, atol=0)
    cam = make(2)
    seen = cam.transform(P[None])[..., :2]
    flipped = cam.mirror().transform(P[None])[..., :2]
    torch.testing.assert_close(C.mirror_keypoints(seen, p), flipped, rtol=0, atol=1e-12)
    if isinstance(cam, C.PerspectiveCamera):
        w = cam.image_size[1]
        uv = C.project_points(P[None], cam)
        vis = torch.cat((uv, torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0], dtype=F64).expand(2, 5)[..., None]), -1)
        out = C.mirror_keypoints(vis, p, image_width=w)
        torch.testing.assert_close(out[..., :2], C.project_points(P[None], cam.mirror()), rtol=0, atol=1e-9)
        assert torch.equal(out[..., 2], vis[:, p, 2])
    with pytest.raises(ValueError, match="permutation: expected a permutation"):
        C.mirror_keypoints(seen, [0, 0, 1, 2, 3])
    with pytest.raises(ValueError, match=r"permutation: expected \(K,\) = \(5,\)"):
        C.mirror_keypoints(seen, [0, 1, 2])
