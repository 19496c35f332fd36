"""The UV map Phi, its inverse and mirror, the texel table against the renderer's texel choice,
texture sampling (UV image, texture flow) and UV export."""

import math

import numpy as np
import pytest
import torch

import renderers
from renderers import cameras
from vmr.model import template as T
from vmr.model import uv as U


@pytest.fixture(scope="module")
def ico():
    return T.icosphere_template(3)


def test_phi_known_points():
    pts = torch.tensor(
        [[0, 0, 1.0], [1, 0, 0], [-1, 0, 0], [0, 2, 0], [0, -3, 0], [1e-12, 0, -1], [1, 1, 0], [-1e-12, 0, -1]],
        dtype=torch.float64,
    )
    uv = U.sphere_to_uv(pts)
    expected = torch.tensor([[0, 0], [0.5, 0], [-0.5, 0], [0, -1], [0, 1], [1, 0], [0.5, -0.5]], dtype=torch.float64)
    torch.testing.assert_close(uv[:5], expected[:5])
    # either side of the seam at the back: x > 0 gives u -> 1, x < 0 gives u -> -1
    assert abs(uv[5, 0] - 1) < 1e-9 and abs(uv[5, 1]) < 1e-12
    assert abs(uv[7, 0] + 1) < 1e-9 and abs(uv[7, 1]) < 1e-12
    torch.testing.assert_close(uv[6], expected[6])  # 45 degrees below the +y pole, toward +x


def test_phi_inverse_round_trips():
    g = torch.Generator().manual_seed(0)
    x = (
        torch.randn(2000, 3, dtype=torch.float64, generator=g)
        * torch.rand(2000, 1, dtype=torch.float64, generator=g)
        * 5
    )
    torch.testing.assert_close(U.uv_to_sphere(U.sphere_to_uv(x)), x / x.norm(dim=1, keepdim=True), atol=1e-12, rtol=0)
    uv = torch.rand(2000, 2, dtype=torch.float64, generator=g) * 2 - 1
    torch.testing.assert_close(U.sphere_to_uv(U.uv_to_sphere(uv)), uv, atol=1e-12, rtol=0)
    # u is periodic
    torch.testing.assert_close(U.uv_to_sphere(uv + torch.tensor([2.0, 0], dtype=torch.float64)), U.uv_to_sphere(uv))


def test_mirror_is_u_to_minus_u():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(1000, 3, dtype=torch.float64, generator=g)
    x = x[U.sphere_to_uv(x)[:, 0].abs() < 0.999]  # away from the seam, where u = +-1 is one meridian
    flipped = x * torch.tensor([-1.0, 1, 1], dtype=torch.float64)
    torch.testing.assert_close(U.sphere_to_uv(flipped), U.mirror_uv(U.sphere_to_uv(x)), atol=1e-12, rtol=0)
    torch.testing.assert_close(U.mirror_uv(U.mirror_uv(U.sphere_to_uv(x))), U.sphere_to_uv(x))


def test_uv_functions_reject_bad_input():
    with pytest.raises(ValueError, match="points"):
        U.sphere_to_uv(torch.zeros(4, 2))
    with pytest.raises(TypeError, match="uv"):
        U.uv_to_sphere(torch.zeros(4, 2, dtype=torch.int64))
    with pytest.raises(ValueError, match="table"):
        U.sample_uv_image(torch.zeros(2, 3, 8, 8), torch.zeros(3, 5, 3))
    with pytest.raises(ValueError, match="flow"):
        U.flow_to_texture(torch.zeros(2, 3, 8, 8), torch.zeros(2, 3, 8, 8), torch.zeros(3, 5, 2))


def _quaternion(axis, degrees):
    return cameras.axis_angle_to_quaternion(
        torch.tensor([axis], dtype=torch.float64), torch.tensor([math.radians(degrees)], dtype=torch.float64)
    )


def _views():
    """Six weak-perspective views (front, back, left, right, top, bottom) of the unit sphere."""
    q = torch.cat(
        [_quaternion([0, 1, 0], a) for a in (0, 180, 90, -90)] + [_quaternion([1, 0, 0], a) for a in (90, -90)]
    )
    b = q.shape[0]
    return cameras.WeakPerspectiveCamera(torch.full((b,), 0.9, dtype=torch.float64),
                                         torch.zeros(b, 2, dtype=torch.float64), q)  # fmt: skip


def test_texel_table_matches_the_renderers_texel_choice(ico):
    """Render the icosphere with one unique colour per texel; the pixel at the projection of each
    table point shows that texel (wherever the pixel centre is safely inside the texel)."""
    r, size = 3, 256
    table = U.texel_uv_table(ico, r)
    nf, nt = ico.num_faces, r * r
    assert table.shape == (nf, nt, 2) and table.dtype == torch.float32
    cam = _views()
    b = cam.scale.shape[0]
    verts = ico.vertices.double()
    fv = renderers.face_vertices(cam.transform(verts.expand(b, -1, -1)), ico.faces)  # (B, F, 3, 3)
    f_id = torch.arange(nf, dtype=torch.float64)[:, None].expand(nf, nt) / (nf - 1)
    k_id = torch.arange(nt, dtype=torch.float64)[None].expand(nf, nt) / (nt - 1)
    tex = torch.stack((f_id, k_id, torch.ones_like(f_id)), -1).expand(b, -1, -1, -1).contiguous()
    s = renderers.RasterSettings(image_size=size, dist_mode="hard", alpha_mode="hard", rgb_mode="hard",
                                 texture_type="surface")  # fmt: skip
    rgba = renderers.rasterize(fv, tex, s, renderer="torch")
    _, face_index = renderers.zbuffer(fv, s, renderer="torch")

    # table point -> unit direction -> the flat face's point on that ray -> NDC -> nearest pixel
    d = U.uv_to_sphere(table.double())  # (F, T, 3)
    corners = verts[ico.faces]  # (F, 3, 3)
    n = torch.linalg.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    p = d * ((n * corners[:, 0]).sum(-1)[:, None] / (n[:, None] * d).sum(-1))[..., None]  # (F, T, 3)
    ndc = cam.transform(p.reshape(1, -1, 3).expand(b, -1, -1)).reshape(b, nf, nt, 3)
    col = torch.round((ndc[..., 0] * size + size - 1) / 2).long().clamp(0, size - 1)
    row = torch.round((size - 1 - ndc[..., 1] * size) / 2).long().clamp(0, size - 1)
    # safe texels: front-facing, and the texel's sub-triangle (the face scaled by 1 / R on screen)
    # keeps its centre 1.5 half-pixel-diagonals from its edges
    xy = fv[..., :2]
    e = torch.stack([xy[:, :, (k + 1) % 3] - xy[:, :, k] for k in range(3)], 2)  # (B, F, 3, 2)
    area2 = e[:, :, 0, 0] * e[:, :, 1, 1] - e[:, :, 0, 1] * e[:, :, 1, 0]
    margin = area2 / (3 * r * e.norm(dim=-1).amax(-1))  # centroid-to-edge distance of a texel, NDC
    half_diagonal = math.sqrt(2) / size
    safe = (margin > 1.5 * half_diagonal)[..., None].expand(-1, -1, nt)
    bi = torch.arange(b)[:, None, None].expand(b, nf, nt)
    visible = face_index[bi, row, col] == torch.arange(nf)[None, :, None]
    tested = safe & visible
    shown = rgba[bi, :, row, col]  # (B, F, T, 4)
    got_f = torch.round(shown[..., 0] * (nf - 1)).long()
    got_k = torch.round(shown[..., 1] * (nt - 1)).long()
    want_k = torch.arange(nt)[None, None].expand(b, nf, nt)
    want_f = torch.arange(nf)[None, :, None].expand(b, nf, nt)
    assert bool((got_f[tested] == want_f[tested]).all())
    wrong = int((got_k[tested] != want_k[tested]).sum())
    assert wrong == 0, f"{wrong} of {int(tested.sum())} texel centres show another texel"
    # the six views test almost every texel of the sphere at least once
    assert tested.any(0).float().mean() > 0.95


def test_sample_uv_image_at_the_table_reads_grid_units(ico):
    """A UV image holding its own grid coordinates returns the table (clamped to the border pixels'
    centres): u is grid x, v grid y, the top row the +y pole."""
    h, w = 32, 64
    table = U.texel_uv_table(ico, 2)
    coords = U.uv_pixel_centres(h, w, dtype=torch.float64).permute(2, 0, 1)[None]  # (1, 2, H, W)
    got = U.sample_uv_image(coords, table)  # (1, F, T, 2)
    lo = torch.tensor([-1 + 1 / w, -1 + 1 / h], dtype=torch.float64)
    torch.testing.assert_close(got[0], torch.maximum(torch.minimum(table.double(), -lo), lo), atol=1e-6, rtol=0)
    # the top rows of a UV image colour the faces around the +y pole
    top = torch.zeros(1, 3, h, w)
    top[:, 0, : h // 4] = 1
    red = U.sample_uv_image(top, table)[0, ..., 0]
    y = U.uv_to_sphere(table)[..., 1]  # rows 0-7 red: v < -0.53 (y > 0.74) red, v > -0.47 (y < 0.67) not
    assert bool((red[y > 0.75] > 1 - 1e-6).all()) and bool((red[y < 0.66] < 1e-6).all())
    assert int((y > 0.75).sum()) > 0 and int((y < 0.66).sum()) > 0


def test_flow_to_texture_follows_the_flow(ico):
    """flow(u, v) = A (u, v) + c; the image holds its own grid coordinates, so the texture of texel t
    is A table[t] + c (inside the image) -- both samplings, both in grid units, y down."""
    hu, wu, s = 16, 32, 48
    table = U.texel_uv_table(ico, 2).double()
    a = torch.tensor([[0.5, 0.1], [-0.2, 0.4]], dtype=torch.float64)
    c = torch.tensor([0.1, -0.3], dtype=torch.float64)
    grid = U.uv_pixel_centres(hu, wu, dtype=torch.float64)  # (Hu, Wu, 2)
    flow = (grid @ a.T + c).permute(2, 0, 1)[None].expand(2, -1, -1, -1)
    image = torch.cat((U.uv_pixel_centres(s, s, dtype=torch.float64).permute(2, 0, 1),
                       torch.ones(1, s, s, dtype=torch.float64)))[None].expand(2, -1, -1, -1)  # fmt: skip
    tex = U.flow_to_texture(flow, image, table)
    assert tex.shape == (2, ico.num_faces, 4, 3)
    lo = torch.tensor([-1 + 1 / wu, -1 + 1 / hu], dtype=torch.float64)
    clamped = torch.maximum(torch.minimum(table, -lo), lo)
    torch.testing.assert_close(tex[0, ..., :2], clamped @ a.T + c, atol=1e-9, rtol=0)
    torch.testing.assert_close(U.sample_uv_image(flow, table)[1], clamped @ a.T + c, atol=1e-9, rtol=0)
    # a flow pointing at the crop's upper-right quadrant (x > 0, y < 0: y down) takes its colour
    quadrants = torch.zeros(1, 3, s, s)
    quadrants[:, 0, : s // 2, s // 2 :] = 1
    up_right = torch.tensor([0.5, -0.5]).view(1, 2, 1, 1).expand(1, 2, hu, wu)
    assert bool((U.flow_to_texture(up_right, quadrants, table.float())[..., 0] > 1 - 1e-6).all())


def test_sampling_gradients():
    g = torch.Generator().manual_seed(3)
    table = torch.rand(3, 4, 2, dtype=torch.float64, generator=g) * 1.6 - 0.8
    flow = (torch.rand(1, 2, 4, 5, dtype=torch.float64, generator=g) * 1.6 - 0.8).requires_grad_()
    image = torch.rand(1, 3, 6, 6, dtype=torch.float64, generator=g).requires_grad_()
    assert torch.autograd.gradcheck(lambda fl, im: U.flow_to_texture(fl, im, table), (flow, image))


def test_export_uvs_split_the_seam_and_round_trip(ico):
    out = U.export_uvs(ico.vertices, ico.faces)
    vt, face_vt, vertex = out
    assert vt.dtype == torch.float32 and face_vt.shape == (ico.num_faces, 3) and vertex.shape == (len(vt),)
    assert torch.equal(vertex[face_vt], ico.faces)  # every corner's vt belongs to that corner's vertex
    # no triangle wraps across the seam: its u spans at most half the range (0.5 in vt units)
    corner = vt[face_vt]  # (F, 3, 2)
    assert float((corner[..., 0].amax(1) - corner[..., 0].amin(1)).max()) <= 0.5
    # and none flips: every UV triangle is counter-clockwise like its face seen from outside (OBJ vt, v up)
    e1, e2 = corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0]
    assert bool((e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0).all())
    # round trip: vt -> grid units -> Phi^-1 is the direction of the vt's vertex
    d = ico.vertices.double() / ico.vertices.double().norm(dim=1, keepdim=True)
    torch.testing.assert_close(U.uv_to_sphere(U.vt_to_uv(vt).double()), d[vertex], atol=1e-6, rtol=0)
    # split vertices: the seam's and the poles', and no others
    count = torch.bincount(vertex, minlength=ico.num_vertices)
    seam = (d[:, 0].abs() < 1e-9) & (d[:, 2] < 0)
    pole = d[:, 1].abs() > 1 - 1e-12
    assert bool((count[seam & ~pole] == 2).all()) and bool((count[pole] > 1).all())
    assert int(count.sum()) == len(vt) and bool((count[~seam & ~pole] >= 1).all())
    # a pole corner takes the mean u of its face's other corners
    uv = U.vt_to_uv(vt)
    for f in torch.nonzero(pole[ico.faces].any(1)).flatten().tolist():
        k = int(torch.nonzero(pole[ico.faces[f]]))
        others = uv[face_vt[f, [(k + 1) % 3, (k + 2) % 3]], 0]
        assert abs(float(uv[face_vt[f, k], 0] - others.mean())) < 1e-6
    # glTF: the same image, origin at its top left
    torch.testing.assert_close(U.gltf_texcoords(vt), torch.stack((vt[:, 0], 1 - vt[:, 1]), -1))
    assert float(U.gltf_texcoords(vt)[vertex == int(torch.nonzero(d[:, 1] > 0.999)[0]), 1].max()) < 1e-6


def test_export_uvs_of_a_mesh_template_that_straddles_the_seam():
    # an icosphere turned about y by an odd angle: faces cross the back meridian without a vertex on it
    ico = T.icosphere_template(2)
    c, s = math.cos(0.3), math.sin(0.3)
    rot = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    v = ico.vertices @ rot.T
    vt, face_vt, vertex = U.export_uvs(v, ico.faces)
    corner = vt[face_vt]
    assert float((corner[..., 0].amax(1) - corner[..., 0].amin(1)).max()) <= 0.5
    e1, e2 = corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0]
    assert bool((e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0).all())
    d = v.double() / v.double().norm(dim=1, keepdim=True)
    torch.testing.assert_close(U.uv_to_sphere(U.vt_to_uv(vt).double()), d[vertex], atol=1e-6, rtol=0)
    assert np.isfinite(vt.numpy()).all()
