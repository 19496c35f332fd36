"""The tie rule of the minima (``renderers.constants``): on an exact tie the lowest-index term
(edge v0v1 before v1v2 before v2v0; w0 before w1 before w2) takes the whole gradient.

The scene is a right triangle whose legs lie on dyadic lines, so that pixel centres on its
diagonal are exactly as far from edge v0v1 as from edge v2v0 (euclidean) and have w1 == w2
exactly (barycentric), and no pixel centre lies on any edge. Moving the leg v2v0 by a tiny
``shift`` breaks every such tie one way or the other; the gradient at the tie must be the limit
from the side where the lower-index term is the strict minimum, and not the other one.
"""

import pytest
import torch

import renderers
from tests.helpers import rasterize

SHIFT = 1e-7
SETTINGS = dict(image_size=8, sigma=2e-2, gamma=5e-2, texture_type="vertex")


def _face(shift: float = 0.0) -> torch.Tensor:
    """(1, 1, 3, 3): v0 = (-3/16, -3/16), legs of length 1 along +x (to v1) and +y (to v2); the
    leg v2v0 moved by ``shift`` in x."""
    v0, v1, v2 = [-0.1875 + shift, -0.1875, 2.0], [0.8125, -0.1875, 3.0], [-0.1875 + shift, 0.8125, 4.0]
    return torch.tensor([[[v0, v1, v2]]], dtype=torch.float64)


def _grad(backend, settings, shift):
    fv = _face(shift).requires_grad_(True)
    tex = torch.eye(3, dtype=torch.float64).reshape(1, 1, 3, 3)
    out = rasterize(fv, tex, settings, renderer=backend)
    upstream = torch.rand(out.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    (out * upstream).sum().backward()
    return fv.grad


# dist_mode -> the shift that makes the lower-index term the strict minimum on the diagonal:
# euclidean: leg v2v0 (edge 2) farther than leg v0v1 (edge 0), i.e. moved left; barycentric:
# w1 (the distance to leg v2v0 over its length) below w2, i.e. the leg moved right.
RULE_SIDE = {"euclidean": -SHIFT, "barycentric": SHIFT}


@pytest.mark.parametrize("dist_mode", sorted(RULE_SIDE))
def test_ties_follow_the_lowest_index_rule(backend, dist_mode):
    settings = renderers.RasterSettings(dist_mode=dist_mode, **SETTINGS)
    at_tie = _grad(backend, settings, 0.0)
    rule = _grad(backend, settings, RULE_SIDE[dist_mode])
    other = _grad(backend, settings, -RULE_SIDE[dist_mode])
    scale = float(at_tie.abs().max())
    # the two one-sided limits differ by O(1): the scene has ties whose rule matters (without
    # one the gradient would be continuous there), and a split in halves would land between them
    assert float((rule - other).abs().max()) > 1e-2 * scale
    torch.testing.assert_close(at_tie, rule, rtol=0, atol=1e-4 * scale)
