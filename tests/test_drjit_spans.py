"""The drjit backend's span expansion (``pairs.find_pairs`` / ``pairs.pairs_of``) gives exactly the
pairs of the torch reference's enumeration (``binning.enumerate_pairs``: the exact grown-box test),
in its order (face-major, then row-major), and with the euclidean pre-cull exactly those minus the
pairs that ``pairs.beyond_an_edge`` culls (whose soundness ``test_cpu_kernel_paths`` checks), on
faces of every size and shape (slivers, points, collinear corners, one behind the camera)."""

from __future__ import annotations

import pytest
import torch

import renderers
from renderers import RasterSettings, binning
from tests.test_cpu_kernel_paths import _scene

drjit_ok = renderers.available().get("drjit") == "available"


@pytest.mark.skipif(not drjit_ok, reason="drjit backend unavailable")
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("sigma", [1e-5, 1e-4, 3e-3])
@pytest.mark.parametrize("size", [(61, 67), (16, 9)])
def test_drjit_spans_match_the_enumeration(dtype, sigma, size):
    renderers.registry.get("drjit")
    import drjit as dr

    from renderers.backends.drjit import arrays as A
    from renderers.backends.drjit.pairs import beyond_an_edge, face_box_pairs

    s = RasterSettings(image_size=size, sigma=sigma)
    fv, _ = _scene(2, 60, "surface", dtype, seed=4)
    b, f = fv.shape[:2]
    ref = binning.enumerate_pairs(fv, s)
    t = A.types_for("cpu", dtype == torch.float64)
    c = A.make_consts(t, s, 1)
    flat = t.Float(fv.reshape(-1).numpy())
    px = t.Float(binning.pixel_x(ref.col, s, dtype).numpy())
    py = t.Float(binning.pixel_y(ref.row, s, dtype).numpy())
    culled = torch.tensor(beyond_an_edge(t, flat, t.UInt32(ref.bf.to(torch.int32).numpy()), px, py, c).numpy())
    assert culled.any() and not culled.all(), "the cull check would be vacuous"
    for cull, want in ((False, slice(None)), (True, ~culled)):
        pairs = face_box_pairs(t, flat, c, b * f, f, s.height, s.width, cull)
        dr.eval(pairs)
        got_bf = torch.tensor(pairs.bf.numpy()).long()
        got_pixel = torch.tensor(pairs.pixel.numpy()).long()
        assert torch.equal(got_bf, ref.bf[want]), f"cull={cull}: faces differ"
        assert torch.equal(got_pixel, ref.pixel[want]), f"cull={cull}: pixels differ"
        assert torch.equal(torch.tensor(pairs.px.numpy()), binning.pixel_x(ref.col[want], s, dtype))
        assert torch.equal(torch.tensor(pairs.py.numpy()), binning.pixel_y(ref.row[want], s, dtype))
