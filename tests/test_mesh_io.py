"""vmr.io.mesh: writers read back by trimesh / read_mesh, the OBJ texture convention, reader errors."""

import numpy as np
import pytest

from vmr.errors import MeshReadError
from vmr.io import read_mesh, write_glb, write_obj, write_textured_obj
from vmr.shapes import default_target

GREEN, BLUE, RED = (0, 255, 0), (0, 0, 255), (255, 0, 0)


@pytest.fixture(scope="module")
def mesh():
    return default_target(1)  # verts (V, 3), faces (F, 3), colours (V, 3)


def _quadrant_texture(h=8, w=8) -> np.ndarray:
    """Top half green; bottom-left red, bottom-right blue (rows top to bottom)."""
    t = np.zeros((h, w, 3), np.uint8)
    t[: h // 2] = GREEN
    t[h // 2 :, : w // 2] = RED
    t[h // 2 :, w // 2 :] = BLUE
    return t


def _uvs_for(n: int) -> tuple[np.ndarray, np.ndarray]:
    """uv per vertex, cycling through three texture regions (OBJ convention, v up), and the colour each must get."""
    places = np.array([[0.5, 0.8], [0.25, 0.2], [0.75, 0.2]])  # top (green), bottom-left (red), bottom-right (blue)
    colours = np.array([GREEN, RED, BLUE]) / 255.0
    k = np.arange(n) % 3
    return places[k], colours[k]


def test_obj_with_vertex_colours_round_trips(tmp_path, mesh):
    v, f, c = mesh
    path = write_obj(tmp_path / "m.obj", v, f, c)
    got = read_mesh(path)
    np.testing.assert_allclose(got.verts, v, atol=1e-6)
    np.testing.assert_array_equal(got.faces, f)
    np.testing.assert_allclose(got.colours, c, atol=1 / 255 + 1e-4)  # trimesh keeps 8-bit colours


def test_obj_without_colours_reads_none(tmp_path, mesh):
    v, f, _ = mesh
    assert read_mesh(write_obj(tmp_path / "m.obj", v, f)).colours is None


@pytest.mark.parametrize("fmt", ["obj", "glb"])
def test_textured_files_keep_the_v_up_convention(tmp_path, mesh, fmt):
    v, f, _ = mesh
    uvs, expected = _uvs_for(len(v))
    if fmt == "obj":
        obj, mtl, png = write_textured_obj(tmp_path / "m.obj", v, f, uvs, _quadrant_texture())
        assert f"map_Kd {png.name}" in mtl.read_text() and f"mtllib {mtl.name}" in obj.read_text()
        path = obj
    else:
        path = write_glb(tmp_path / "m.glb", v, f, uvs=uvs, texture=_quadrant_texture())
    got = read_mesh(path)
    np.testing.assert_allclose(got.verts, v, atol=1e-6)
    np.testing.assert_allclose(got.colours, expected, atol=0.02)  # the texel under each vertex's uv


def test_seams_through_face_uvs(tmp_path):
    """Two triangles sharing an edge whose corners take different uvs on each side."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    f = np.array([[0, 1, 2], [2, 1, 3]])
    uvs = np.array([[0.5, 0.8], [0.25, 0.2], [0.75, 0.2]])
    face_uvs = np.array([[0, 0, 0], [1, 1, 1]])  # face 0 all green, face 1 all red
    path = write_glb(tmp_path / "s.glb", v, f, uvs=uvs, texture=_quadrant_texture(), face_uvs=face_uvs)
    got = read_mesh(path)
    assert len(got.verts) == 6  # vertices 1 and 2 split at the seam
    colours = {tuple(np.round(c, 1)) for c in got.colours}
    assert colours == {(0.0, 1.0, 0.0), (1.0, 0.0, 0.0)}
    obj, _, _ = write_textured_obj(tmp_path / "s.obj", v, f, uvs, _quadrant_texture(), face_uvs)
    assert "f 3/2 2/2 4/2" in obj.read_text()


def test_glb_with_vertex_colours_round_trips(tmp_path, mesh):
    v, f, c = mesh
    got = read_mesh(write_glb(tmp_path / "m.glb", v, f, colours=c))
    np.testing.assert_allclose(got.verts, v, atol=1e-6)
    np.testing.assert_allclose(got.colours, c, atol=1 / 255 + 1e-4)


def test_writers_name_bad_arguments(tmp_path, mesh):
    v, f, c = mesh
    with pytest.raises(ValueError, match="colours: expected shape"):
        write_obj(tmp_path / "x.obj", v, f, c[:-1])
    with pytest.raises(ValueError, match="faces: indices"):
        write_obj(tmp_path / "x.obj", v, f + len(v))
    with pytest.raises(ValueError, match="uvs and texture go together"):
        write_glb(tmp_path / "x.glb", v, f, uvs=np.zeros((len(v), 2)))
    with pytest.raises(ValueError, match="texture: expected an"):
        write_textured_obj(tmp_path / "x.obj", v, f, np.zeros((len(v), 2)), np.zeros((4, 4)))


@pytest.mark.parametrize("text, reason", [
    ("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or Inf"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "cannot be parsed"),
    ("v 0 0 0\n", "no faces"),
])  # fmt: skip
def test_reader_errors_name_file_and_reason(tmp_path, text, reason):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(MeshReadError, match=reason) as info:
        read_mesh(path)
    assert str(path) in str(info.value) and info.value.path == path


def test_reader_refuses_folders_and_missing_files(tmp_path):
    with pytest.raises(MeshReadError, match="is not a file"):
        read_mesh(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_mesh(tmp_path / "none.obj")
