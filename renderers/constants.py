"""Numeric constants and rules of the soft rasterizer that every backend shares.

The spec (``../shared/spec/soft-rasterizer.md``) leaves a few numbers to the implementation;
they are defined here once, and the torch, warp and drjit backends import them, so a change
reaches all three together (the conformance suite compares the backends with each other).

Epsilons (floors that keep a degenerate face finite; each bounds one division):

- ``AREA_EPS``: the doubled signed 2-D area is floored to ``|area| >= AREA_EPS`` (sign kept, 0
  counts as +) before the barycentrics divide by it (spec step 2). No gradient flows through a
  floored area.
- ``WSUM_EPS``: the sum of the clipped barycentrics is floored to ``WSUM_EPS`` before it
  normalizes them (spec step 5).
- ``ZINV_EPS``: ``sum_k w'_k / z_k`` is floored to ``ZINV_EPS`` before ``z_p = 1 / sum``: it is
  > 0 except when every clipped barycentric is exactly 0 (a face collapsed to a point or a line
  through the pixel centre), where the spec's ``z_p = 1/0`` lies beyond far anyway; the floor keeps
  that z_p finite (1e12 > far) so that its unused gradient is 0 instead of NaN.
- ``SOFTPLUS_LINEAR``: ``softplus(a) = a`` (and its derivative 1) for ``a > SOFTPLUS_LINEAR``,
  as ``torch.nn.functional.softplus``'s default threshold: ``log1p(exp(-a)) < 2.1e-9`` there.

The tie rule of a minimum (the coverage distance of spec step 3):

    The minimum over the edges (v0v1, v1v2, v2v0) of the squared distance (euclidean), and over
    (w0, w1, w2) (barycentric), passes its whole gradient to the *lowest-index* term among the
    minimal ones.

It is what ``min(min(a, b), c)`` gives when each two-way minimum passes its gradient to its first
argument on a tie (``a <= b``), a valid subgradient (torch's own ``minimum`` / ``amin`` would split
it). Away from exact ties every rule gives the same gradient; tests/conformance/test_tie_rule.py
checks the rule on a scene with exact ties.

Mode codes: the integer code of each mode string is its position in the settings' mode tuples
(``renderers.settings.DIST_MODES`` etc.), for kernels that take modes as int arguments.
"""

from __future__ import annotations

from .settings import ALPHA_MODES, DIST_MODES, RGB_MODES, TEXTURE_TYPES

AREA_EPS = 1e-10
WSUM_EPS = 1e-5
ZINV_EPS = 1e-12
SOFTPLUS_LINEAR = 20.0


def _codes(modes: tuple[str, ...]) -> dict[str, int]:
    return {mode: code for code, mode in enumerate(modes)}


DIST_CODES = _codes(DIST_MODES)  # {"euclidean": 0, "barycentric": 1, "hard": 2}
ALPHA_CODES = _codes(ALPHA_MODES)  # {"prod": 0, "sum": 1, "hard": 2}
RGB_CODES = _codes(RGB_MODES)  # {"softmax": 0, "hard": 1}
TEXTURE_CODES = _codes(TEXTURE_TYPES)  # {"surface": 0, "vertex": 1}


def mode_codes(settings) -> tuple[int, int, int, int, int]:
    """(dist, alpha, rgb, texture, double_sided) codes of a ``RasterSettings``, as ints."""
    return (
        DIST_CODES[settings.dist_mode],
        ALPHA_CODES[settings.alpha_mode],
        RGB_CODES[settings.rgb_mode],
        TEXTURE_CODES[settings.texture_type],
        int(settings.double_sided),
    )

