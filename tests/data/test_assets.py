"""Asset loaders, registry, keypoints and the procedural bird (vmr.data.*)."""

from __future__ import annotations

import numpy as np
import pytest

from vmr.data.assets import flip_faces, normalize, signed_volume
from vmr.data.keypoints import KEYPOINT_NAMES, flip_permutation, keypoint_table, keypoints_for
from vmr.data.procedural import loft, procedural_bird
from vmr.data.registry import RO_ME_BIRDS, RO_ME_QUADRUPEDS, list_assets, load_asset, resolve_data_root
from vmr.data.threejs import parse_faces


@pytest.fixture(scope="module")
def data_root(need_data):
    return need_data("ro_me_animals")


def _check_common(m, frames=(1, 2)):
    v, f = m.vertices, m.faces
    assert v.dtype == np.float32 and v.ndim == 2 and v.shape[1] == 3
    assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3
    assert f.min() >= 0 and f.max() < len(v)
    assert signed_volume(v, f) > 0, "faces must be CCW seen from outside (positive signed volume)"
    assert np.isfinite(v).all()
    if m.num_frames > 1:
        moved = max(float(np.abs(m.frame(k) - v).max()) for k in frames)
        assert moved > 1e-3 * float(np.ptp(v, axis=0).max()), "animation frames equal the base shape"
        assert m.frame(0.5).shape == v.shape
    colors = m.face_colors if m.face_colors is not None else m.vertex_colors
    if colors is not None:
        assert colors.min() >= 0 and colors.max() <= 1


# ---------------------------------------------------------------------------------------------
# pure units (no shared data)


def test_parse_faces_general_bits():
    # quad with material + face uv + vertex uvs + face normal + vertex normals + face colour + vertex colours
    mask = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128
    rec = [mask, 0, 1, 2, 3, 7, 9, 10, 11, 12, 13, 5, 20, 21, 22, 23, 4, 30, 31, 32, 33]
    tri = [66, 4, 5, 6, 0, 2]  # triangle, material, face colour
    tris, record, cidx = parse_faces(rec + tri, num_uv_layers=1)
    assert tris.tolist() == [[0, 1, 3], [1, 2, 3], [4, 5, 6]]
    assert record.tolist() == [0, 0, 1]
    assert cidx.tolist() == [4, 4, 2]


def test_signed_volume_and_flip():
    v, f = loft(np.array([[0, 0, -1.0], [0, 0, 0], [0, 0, 1.0]]), 0.5, 0.5)
    assert signed_volume(v, f) > 0
    assert signed_volume(v, flip_faces(f)) < 0


def test_procedural_bird_without_shared_data(tmp_path, monkeypatch):
    monkeypatch.setenv("VMR_DATA", str(tmp_path / "nothing_here"))
    m = load_asset("procedural/bird", data_root=tmp_path / "nothing_here", seed=3)
    assert m.category == "bird" and m.topology == "procedural_bird"
    _check_common(m, frames=(6, 12))
    assert m.vertex_colors is not None and m.vertex_colors.shape == m.vertices.shape
    assert list_assets(tmp_path / "nothing_here") == ["procedural/bird", "procedural/quadruped", "procedural/wader"]
    with pytest.raises(FileNotFoundError, match="VMR_DATA"):
        load_asset("ro_me/eagle", data_root=tmp_path / "nothing_here")
    with pytest.raises(KeyError, match="known"):
        load_asset("no_such_animal")


def test_procedural_bird_deterministic_and_flaps():
    a, b, c = procedural_bird(seed=1), procedural_bird(seed=1), procedural_bird(seed=2)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.frame(7.5), b.frame(7.5))
    np.testing.assert_array_equal(a.vertex_colors, b.vertex_colors)
    assert not np.allclose(a.vertices, c.vertices)
    assert a.faces.shape == c.faces.shape  # one topology for every seed
    names, idx = keypoints_for(a)
    tip = idx[names.index("left_wing_tip")]
    ys = [a.frame(t)[tip, 1] for t in range(0, a.num_frames, 4)]
    assert max(ys) - min(ys) > 0.3, "wing tips must move up and down"
    np.testing.assert_allclose(a.frame(0), a.frame(a.num_frames), atol=1e-5)  # loops
    # keypoints by construction equal keypoints.json for every seed
    _, idx_c = keypoints_for(c)
    table = keypoint_table()["topologies"]["procedural_bird"]["keypoints"]
    assert [table[n] for n in names] == idx.tolist() == idx_c.tolist()
    beak = a.vertices[idx[names.index("beak")]]
    assert beak[2] == a.vertices[:, 2].max()  # head toward +z
    assert a.vertices[idx[names.index("left_eye")], 0] > 0  # animal's left is +x


def test_normalize_keeps_animation_consistent():
    m = procedural_bird(seed=0, num_frames=8)
    n = normalize(m)
    assert np.isclose(np.linalg.norm(n.vertices, axis=1).max(), 1.0, atol=1e-5)
    s = n.meta["units_scale"]
    np.testing.assert_allclose((m.frame(3) - np.array(n.meta["units_offset"])) * s, n.frame(3), atol=1e-5)


def test_flip_permutation():
    for cat, names in KEYPOINT_NAMES.items():
        p = flip_permutation(cat)
        assert sorted(p.tolist()) == list(range(len(names)))
        assert names[p[names.index("left_eye")]] == "right_eye"


def test_data_root_env(tmp_path, monkeypatch):
    monkeypatch.setenv("VMR_DATA", str(tmp_path))
    assert resolve_data_root() == tmp_path


# ---------------------------------------------------------------------------------------------
# shared data


RO_ME_COUNTS = {
    **{n: (315, 626) for n in RO_ME_BIRDS},
    **{n: (494, 984) for n in RO_ME_QUADRUPEDS},
    "flamingo": (273, 542),
    "goat": (350, 696),
    "elk": (596, 1176),
}


@pytest.mark.parametrize("name", sorted(RO_ME_COUNTS))
def test_ro_me(data_root, name):
    m = load_asset(f"ro_me/{name}", data_root=data_root)
    assert (len(m.vertices), len(m.faces)) == RO_ME_COUNTS[name]
    assert m.face_colors is not None and m.face_colors.shape == (len(m.faces), 3)
    assert m.num_frames >= 10
    _check_common(m)
    np.testing.assert_allclose(m.frame(0), m.vertices)  # frame 0 is the base shape
    np.testing.assert_allclose(m.frame(0.5), 0.5 * (m.frame(0) + m.frame(1)), atol=1e-4)
    # facing +z: the head end (beak / nose: keypoint 0) is in the front half
    names, idx = keypoints_for(m)
    z = m.vertices[:, 2]
    assert m.vertices[idx[0], 2] > 0.5 * (z.min() + z.max())


@pytest.mark.parametrize("name", ["Flamingo", "Horse"])
def test_glb_morph(data_root, name):
    m = load_asset(f"glb/{name}", data_root=data_root)
    ref = load_asset(f"ro_me/{name.lower()}", data_root=data_root)
    assert len(m.faces) == len(ref.faces)
    assert m.vertex_colors is not None
    _check_common(m)
    # same artwork: frame k matches the ro.me absolute frame k (up to the export's rounding)
    from scipy.spatial import cKDTree

    for k in (0, 3):
        d, _ = cKDTree(ref.frame(k)).query(m.frame(k))
        assert d.max() < 0.01 * np.ptp(ref.vertices, axis=0).max()
    # colours agree with the ro.me sRGB face colours (COLOR_0 colour spaces handled)
    assert abs(float(m.vertex_colors.mean()) - float(ref.face_colors.mean())) < 0.1


@pytest.mark.parametrize("name", ["Cow", "Deer", "Fox", "Horse", "Wolf"])
def test_quaternius(data_root, name):
    m = load_asset(f"quaternius/{name}", data_root=data_root, clip="Gallop")
    assert m.meta["clip"] == "Gallop" and "Walk" in m.meta["clips"]
    assert m.vertex_colors is not None and m.category == "quadruped"
    _check_common(m, frames=(3, 6))
    # loops: the frame after the last one is frame 0
    np.testing.assert_allclose(m.frame(m.num_frames - 1e-4), m.frame(0), atol=1e-2)
    # standing on the ground, +y up, head (nose keypoint) toward +z
    names, idx = keypoints_for(m)
    bind = m.meta["bind_vertices"]
    assert bind[idx[names.index("nose")], 2] > 0.3 * np.ptp(bind[:, 2])
    assert abs(bind[:, 1].min()) < 0.05 * np.ptp(bind[:, 1])


def test_quaternius_clip_names(data_root):
    walk = load_asset("quaternius/Fox/Walk", data_root=data_root)
    idle = load_asset("quaternius/fox", data_root=data_root, clip="idle")
    assert walk.meta["clip"] == "Walk" and idle.meta["clip"] == "Idle"
    with pytest.raises(ValueError, match="available"):
        load_asset("quaternius/Fox", data_root=data_root, clip="Moonwalk")


def test_static_meshes(data_root):
    cow = load_asset("cow", data_root=data_root)
    assert cow.num_frames == 1 and len(cow.faces) == 5856
    assert cow.uvs is not None and cow.uvs.shape == (len(cow.vertices), 2)
    assert cow.texture is not None and cow.texture.shape == (1024, 1024, 3)
    _check_common(cow)
    names, idx = keypoints_for(cow)
    assert cow.vertices[idx[names.index("nose")], 2] > 0  # rotated to face +z
    bunny = load_asset("bunny", data_root=data_root)
    assert bunny.vertices.shape == (35947, 3) and len(bunny.faces) == 69451
    assert keypoints_for(bunny)[0] == []


def test_list_assets(data_root):
    names = list_assets(data_root)
    for n in ("ro_me/flamingo", "glb/Horse", "quaternius/Fox", "cow", "bunny", "procedural/bird"):
        assert n in names
    assert len([n for n in names if n.startswith("ro_me/")]) == 20


def test_keypoints_every_topology(data_root):
    table = keypoint_table()["topologies"]
    seen = set()
    for name in list_assets(data_root):
        if name == "bunny":
            continue
        kw = {"clip": "Walk"} if name.startswith("quaternius") else {}
        m = load_asset(name, data_root=data_root, **kw)
        names, idx = keypoints_for(m)
        assert names == KEYPOINT_NAMES[m.category]
        assert idx.dtype == np.int64 and idx.shape == (len(names),)
        assert ((idx >= -1) & (idx < len(m.vertices))).all()
        assert (idx >= 0).sum() >= 12, f"{name}: only {(idx >= 0).sum()} keypoints"
        assert len(set(idx[idx >= 0].tolist())) == (idx >= 0).sum(), f"{name}: duplicate keypoint vertices"
        # the animal's left is +x (rest shapes of the shared topologies are posed: compare eyes)
        v = m.vertices
        assert v[idx[names.index("left_eye")], 0] > v[idx[names.index("right_eye")], 0]
        seen.add(m.topology)
    assert seen == set(table), f"topologies without an asset: {set(table) - seen}"
