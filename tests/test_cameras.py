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
