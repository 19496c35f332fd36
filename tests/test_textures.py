"""UV images to surface texels, texel centres and the selection rule agree; faces gather correctly."""

import pytest
import torch

import renderers
from renderers.backends.torch.terms import texel_index
from renderers.textures import sample_uv_image, texel_barycentrics, texel_uvs, uv_to_surface_textures


@pytest.mark.parametrize("r", [1, 2, 3, 4, 6, 8])
def test_texel_centre_selects_its_own_texel(r):
    w = texel_barycentrics(r, torch.float64)
    assert torch.allclose(w.sum(-1), torch.ones(r * r, dtype=torch.float64))
    assert (w > 0).all()
    torch.testing.assert_close(texel_index(w, r), torch.arange(r * r))


def test_uv_sampling_of_a_constant_and_a_gradient_image():
    img = torch.zeros(1, 3, 8, 16, dtype=torch.float64)
    img[:, 0] = torch.linspace(0, 1, 16, dtype=torch.float64)  # red grows with u
    img[:, 1] = 0.25
    uvs = torch.tensor([[[[0.5, 0.5], [0.0, 1.0]]]], dtype=torch.float64)
    out = sample_uv_image(img, uvs)
    assert out.shape == (1, 1, 2, 3)
    assert torch.allclose(out[..., 1], torch.full((1, 1, 2), 0.25, dtype=torch.float64))
    assert abs(float(out[0, 0, 0, 0]) - 0.5) < 0.05 and float(out[0, 0, 1, 0]) == 0.0


def test_uv_to_surface_textures_shapes_and_gradient():
    face_uvs = torch.rand(5, 3, 2, dtype=torch.float64)
    img = torch.rand(2, 3, 16, 16, dtype=torch.float64, requires_grad=True)
    tex = uv_to_surface_textures(img, face_uvs, 3)
    assert tex.shape == (2, 5, 9, 3)
    tex.sum().backward()
    assert img.grad.abs().sum() > 0
    assert texel_uvs(face_uvs, 3).shape == (5, 9, 2)


def test_face_vertices_and_index_errors():
    verts = torch.rand(2, 4, 3)
    faces = torch.tensor([[0, 1, 2], [2, 1, 3]])
    fv = renderers.face_vertices(verts, faces)
    assert fv.shape == (2, 2, 3, 3) and torch.equal(fv[1, 1, 2], verts[1, 3])
    with pytest.raises(IndexError, match=r"faces.*\[0, 4\)"):
        renderers.face_vertices(verts, torch.tensor([[0, 1, 4]]))
    with pytest.raises(TypeError, match="integer"):
        renderers.face_vertices(verts, faces.float())
