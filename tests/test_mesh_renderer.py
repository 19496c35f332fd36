"""MeshRenderer (projection + gathering + the public rasterize/zbuffer in one module), its
silhouette path on every backend, half precision, face checks, mirror() composed with
rendering, and the validated backend handles that renderers.get returns."""

import inspect

import pytest
import torch
import trimesh

import renderers
from renderers import cameras as C
from renderers.render import MeshRenderer

F64 = torch.float64
SIZE = (20, 28)
SETTINGS = renderers.RasterSettings(image_size=SIZE, sigma=1e-3, gamma=1e-2, texture_type="vertex")


def _mesh(batch=2, dtype=F64, seed=0):
    """A lumpy (not mirror-symmetric) icosphere: verts (B, V, 3), faces (F, 3) int64, colours (B, V, 3)."""
    m = trimesh.creation.icosphere(subdivisions=1)
    g = torch.Generator().manual_seed(seed)
    v = torch.tensor(m.vertices, dtype=dtype)
    v = v * torch.tensor([1.2, 0.8, 1.0], dtype=dtype) + 0.08 * torch.randn(batch, len(v), 3, generator=g, dtype=dtype)
    faces = torch.tensor(m.faces, dtype=torch.int64)
    colours = torch.rand(batch, len(m.vertices), 3, generator=g, dtype=dtype)
    return v, faces, colours


def _weak(n, dtype=F64):
    q = C.view_quaternion(torch.linspace(0.3, 2.0, n, dtype=dtype), torch.linspace(-0.3, 0.4, n, dtype=dtype))
    return C.WeakPerspectiveCamera(torch.full((n,), 0.6, dtype=dtype), torch.tensor([[0.1, -0.05]], dtype=dtype)
                                   .expand(n, 2), q, z_offset=5.0)  # fmt: skip


def _persp(n, dtype=F64):
    eye = C.orbit_eyes(n, 4.0, 20.0, dtype=dtype) + torch.tensor([0.2, 0.1, 0.0], dtype=dtype)
    return C.PerspectiveCamera.look_at(eye, torch.zeros(n, 3, dtype=dtype), 45.0, SIZE)


def _available():
    return [n for n, s in renderers.available().items() if s == "available" and "cpu" in renderers.get(n).devices]


def test_forward_is_the_documented_pipeline():
    v, f, col = _mesh()
    cam = _persp(2)
    mr = MeshRenderer(SETTINGS, renderer="torch")
    fv = renderers.face_vertices(cam.transform(v), f)
    want = renderers.rasterize(fv, renderers.face_vertices(col, f), SETTINGS)
    out = mr(v, f, col, cam)
    assert out.shape == (2, 4, *SIZE) and out.dtype == F64
    assert torch.equal(out, want)
    assert torch.equal(mr(v, f, renderers.face_vertices(col, f), cam), want)  # per-corner colours
    depth, index = mr.zbuffer(v, f, cam)
    want_d, want_i = renderers.zbuffer(fv, SETTINGS)
    assert torch.equal(depth, want_d) and torch.equal(index, want_i) and (index >= 0).any()


def test_surface_textures_and_texture_errors():
    v, f, _ = _mesh()
    mr = MeshRenderer(SETTINGS, texture_type="surface")
    tex = torch.rand(1, len(f), 4, 3, dtype=F64)  # batch 1 broadcasts to the two meshes
    out = mr(v, f, tex, _weak(1))
    assert out.shape == (2, 4, *SIZE)
    torch.testing.assert_close(out[1:], mr(v[1:], f, tex, _weak(1)), rtol=0, atol=0)
    with pytest.raises(ValueError, match="per-vertex colours .* need texture_type='vertex'"):
        mr(v, f, torch.rand(2, v.shape[1], 3, dtype=F64), _weak(1))
    with pytest.raises(ValueError, match=r"textures: batch 3 does not match the images' batch 2"):
        mr(v, f, torch.rand(3, len(f), 4, 3, dtype=F64), _weak(1))
    with pytest.raises(ValueError, match=r"V=\d+ as in the other inputs"):
        MeshRenderer(SETTINGS)(v, f, torch.rand(2, 5, 3, dtype=F64), _weak(1))


@pytest.mark.parametrize("make", [_weak, _persp], ids=["weak", "perspective"])
def test_batches_broadcast_like_the_cameras(make):
    v, f, col = _mesh(3)
    mr = MeshRenderer(SETTINGS)
    one_cam = mr(v, f, col, make(1))
    one_mesh = mr(v[:1], f, col[:1], make(3))
    for b in range(3):
        torch.testing.assert_close(one_cam[b : b + 1], mr(v[b : b + 1], f, col[b : b + 1], make(1)), rtol=0, atol=0)
        torch.testing.assert_close(one_mesh[b : b + 1], mr(v[:1], f, col[:1], make(3)[b]), rtol=0, atol=0)


@pytest.mark.parametrize("rgb_mode", ["softmax", "hard"])
@pytest.mark.parametrize("name", renderers.known())
def test_silhouette_is_the_alpha_channel_on_every_backend(name, rgb_mode):
    if name not in _available():
        pytest.skip(f"backend {name!r} is not available on the CPU here")
    v, f, col = _mesh(2, torch.float32)
    cam = _persp(2, torch.float32)
    surface = SETTINGS.replace(texture_type="surface", rgb_mode=rgb_mode)
    mr = MeshRenderer(surface, renderer=name)
    v1 = v.clone().requires_grad_()
    sil = mr.silhouette(v1, f, cam)
    assert sil.shape == (2, *SIZE) and 0.05 < float(sil.detach().mean()) < 0.95
    v2 = v.clone().requires_grad_()
    alpha = mr(v2, f, torch.rand(1, len(f), 9, 3), cam)[:, 3]
    up = torch.randn_like(sil)
    (sil * up).sum().backward()
    (alpha * up).sum().backward()
    if "cpu" in renderers.get(name).deterministic:  # the alpha-only path: the same sums, in the same order
        assert torch.equal(sil, alpha) and torch.equal(v1.grad, v2.grad)
    else:  # sums by atomics: to float rounding
        torch.testing.assert_close(sil, alpha, rtol=0, atol=1e-6)
        torch.testing.assert_close(v1.grad, v2.grad, rtol=1e-4, atol=1e-5)


def test_faces_are_checked_once_per_tensor_and_again_after_a_change():
    v, f, col = _mesh()
    mr = MeshRenderer(SETTINGS)
    cam = _weak(1)
    with pytest.raises(TypeError, match="faces: expected dtype int64, got torch.int32"):
        mr.silhouette(v, f.int(), cam)
    with pytest.raises(ValueError, match=r"faces: expected shape \(F, 3\)"):
        mr.silhouette(v, f[:, :2].contiguous(), cam)
    with pytest.raises(IndexError, match=r"faces: indices must lie in \[0, \d+\)"):
        mr.silhouette(v, f + 1, cam)
    f = f.clone()
    mr.silhouette(v, f, cam)
    assert mr._faces_ok is not None  # validated and remembered
    f[0, 0] = v.shape[1]  # an in-place change invalidates the check
    with pytest.raises(IndexError, match="faces"):
        mr.silhouette(v, f, cam)


@pytest.mark.parametrize("half", [torch.float16, torch.bfloat16])
def test_half_precision_inputs_are_rendered_in_float32(half):
    v, f, col = _mesh(2, torch.float32)
    cam = _weak(2, torch.float32)
    mr = MeshRenderer(SETTINGS)
    vh = v.to(half).requires_grad_()
    out = mr(vh, f, col.to(half), cam.to(half))
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, mr(vh.detach().float(), f, col.to(half).float(), cam.to(half).to(torch.float32)),
                               rtol=0, atol=0)  # fmt: skip
    out[:, 3].sum().backward()
    assert vh.grad is not None and vh.grad.dtype == half
    assert mr.silhouette(vh, f, cam).dtype == torch.float32


def test_autocast_is_off_inside():
    v, f, col = _mesh(2, torch.float32)
    cam = _persp(2, torch.float32)
    mr = MeshRenderer(SETTINGS)
    plain = mr(v, f, col, cam)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under = mr(v, f, col, cam)
        depth, _ = mr.zbuffer(v, f, cam)
    assert under.dtype == torch.float32 and depth.dtype == torch.float32
    assert torch.equal(under, plain)


def test_dtype_mismatch_names_verts_and_camera():
    v, f, col = _mesh(2, F64)
    mr = MeshRenderer(SETTINGS)
    with pytest.raises(TypeError, match="verts: dtype torch.float64 differs from the camera's torch.float32"):
        mr(v, f, col, _weak(1, torch.float32))
    with pytest.raises(TypeError, match="textures: dtype torch.float32 differs from verts' torch.float64"):
        mr(v, f, col.float(), _weak(1))
    with pytest.raises(TypeError, match="camera: expected a camera with transform"):
        mr.silhouette(v, f, object())
    with pytest.raises(renderers.BackendUnavailableError, match="unknown renderer 'opengl'"):
        MeshRenderer(SETTINGS, renderer="opengl")


@pytest.mark.parametrize("make", [_weak, _persp], ids=["weak", "perspective"])
def test_mirror_camera_renders_the_flipped_image_of_the_mirrored_mesh(make):
    """Identity: render(M, cam.mirror()) == hflip(render(mirror_mesh(M), cam)), colours included,
    through MeshRenderer on the torch backend (float64, a non-square image, a non-symmetric mesh)."""
    v, f, col = _mesh(2)
    cam = make(2)
    mv, mf = C.mirror_mesh(v, f)
    mr = MeshRenderer(SETTINGS)
    a = mr(v, f, col, cam.mirror())
    b = mr(mv, mf, col, cam).flip(-1)
    assert float(a[:, 3].mean()) > 0.05
    torch.testing.assert_close(a, b, rtol=0, atol=1e-9)
    # and the mirror is not the identity: the unflipped render differs
    assert float((a - mr(v, f, col, cam)).abs().max()) > 0.1


# ---------------------------------------------------------------------------------------------
# the public backend handles


def _has_static(obj, name: str) -> bool:
    try:
        inspect.getattr_static(obj, name)
    except AttributeError:
        return False
    return True


def _protocol_members(proto) -> set[str]:
    """The data members (annotations) and methods a Protocol class declares itself."""
    methods = {n for n, v in vars(proto).items() if callable(v) and not n.startswith("_")}
    return set(proto.__annotations__) | methods


def test_get_returns_a_validating_handle():
    h = renderers.get("torch")
    # isinstance against a runtime-checkable Protocol finds members by hasattr up to Python 3.11
    # and by inspect.getattr_static from 3.12 on (no __getattr__): check the static lookup on
    # every Python, so a member the handle only forwards fails here and not just on 3.12
    missing = [m for m in sorted(_protocol_members(renderers.Renderer)) if not _has_static(h, m)]
    assert not missing, f"Backend lacks Renderer members {missing} under a static lookup"
    assert isinstance(h, renderers.Backend) and isinstance(h, renderers.Renderer)
    assert isinstance(h.supports_double_backward, bool)
    assert h.name == "torch" and "cpu" in h.devices and h.supports_float64
    assert renderers.get(h) is h and h == renderers.get("torch")
    with pytest.raises(ValueError, match=r"face_vertices: expected shape \(B, F, 3, 3\)"):
        h.rasterize(torch.zeros(1, 2, 3), torch.zeros(1, 2, 3, 3), image_size=8)
    with pytest.raises(ValueError, match="face_vertices: contains NaN"):
        h.zbuffer(torch.full((1, 1, 3, 3), float("nan")), image_size=8)
    v, f, col = _mesh(1)
    fv = renderers.face_vertices(_persp(1).transform(v), f)
    tex = renderers.face_vertices(col, f)
    assert torch.equal(h.rasterize(fv, tex, SETTINGS), renderers.rasterize(fv, tex, SETTINGS, renderer="torch"))
    assert torch.equal(h.zbuffer(fv, SETTINGS)[1], renderers.zbuffer(fv, SETTINGS)[1])
    with pytest.raises(AttributeError, match="read-only"):
        h.name = "other"
    assert not any(callable(getattr(h, a, None)) for a in dir(h) if not a.startswith("_") and a not in
                   ("rasterize", "zbuffer", "reentrant"))  # fmt: skip
    assert h.reentrant(SETTINGS) == h.deterministic  # deterministic implies reentrant


def test_handle_forwards_plain_backend_attributes_only():
    class Fake:
        name, devices, supports_float64, deterministic = "fake", ("cpu",), True, ("cpu",)
        supports_double_backward = False
        supports_double_backward = False
        version = (1, 2)

        def rasterize(self, face_vertices, textures, settings):
            return torch.zeros(face_vertices.shape[0], 4, settings.height, settings.width, dtype=face_vertices.dtype)

        def zbuffer(self, face_vertices, settings):
            raise AssertionError("not called")

        def internal(self):
            raise AssertionError("not reachable")

    h = renderers.get(Fake())
    assert h.version == (1, 2) and h.deterministic == ("cpu",) and h.supports_double_backward is False
    with pytest.raises(AttributeError, match="not part of the public API"):
        _ = h.internal
    with pytest.raises(ValueError, match="face_vertices"):  # validated before Fake.rasterize runs
        h.rasterize(torch.zeros(2, 3, 3), torch.zeros(1, 2, 3, 3), image_size=4)
    out = h.rasterize(torch.rand(1, 2, 3, 3) + 2, torch.zeros(1, 2, 3, 3), image_size=4, texture_type="vertex")
    assert out.shape == (1, 4, 4, 4)
    assert h.reentrant(SETTINGS) == ("cpu",)  # no reentrant of its own: its determinism

    class FixedOrderBackward(Fake):
        deterministic = ()
        devices = ("cpu", "cuda")

        def reentrant(self, settings):
            return ("cuda",) if settings.rgb_mode == "softmax" else ()

    h = renderers.get(FixedOrderBackward())
    assert h.reentrant(SETTINGS) == ("cuda",) and h.reentrant(SETTINGS.replace(rgb_mode="hard")) == ()


def test_face_check_cache_survives_pickling_and_new_tensors_are_checked():
    import copy

    v, f, col = _mesh()
    mr = MeshRenderer(SETTINGS)
    mr.silhouette(v, f, _weak(1))
    twin = copy.deepcopy(mr)
    assert twin._faces_ok is None and torch.equal(twin.silhouette(v, f, _weak(1)), mr.silhouette(v, f, _weak(1)))
    bad = f.clone()
    bad[-1, -1] = -1  # a different tensor of the same shape is checked again
    with pytest.raises(IndexError, match="faces"):
        mr.silhouette(v, bad, _weak(1))


def test_unavailable_backend_reasons(monkeypatch):
    """A missing dependency gets the install hint; a malformed setting (``BackendSettingError``)
    names the setting and no install hint, in ``available()`` and in ``get``'s error."""
    from renderers import registry

    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # the registrations end with the test

    def missing():
        raise ImportError("no module named 'fancy'")

    def malformed():
        raise registry.BackendSettingError("VMR_FANCY=2: expected 0 or 1")

    renderers.register("fancy-missing", missing, install_hint="pip install fancy")
    renderers.register("fancy-setting", malformed, install_hint="pip install fancy")
    reasons = renderers.available()
    assert reasons["fancy-missing"] == "unavailable: ImportError: no module named 'fancy' (install: pip install fancy)"
    assert reasons["fancy-setting"] == "unavailable: BackendSettingError: VMR_FANCY=2: expected 0 or 1"
    with pytest.raises(renderers.BackendUnavailableError, match="install it with: pip install fancy"):
        renderers.get("fancy-missing")
    with pytest.raises(renderers.BackendUnavailableError, match=r"VMR_FANCY=2: expected 0 or 1\); available") as err:
        renderers.get("fancy-setting")
    assert "install" not in str(err.value)
