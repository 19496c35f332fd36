"""The one sRGB transfer-function pair (IEC 61966-2-1) of the project.

Colours of :class:`~vmr.data.types.AnimatedMesh`, backgrounds and stored images are display
(sRGB-encoded) values in [0, 1]; glTF stores linear values and the path tracer works in linear
light, so loaders and renderers convert with these two functions only.
"""

from __future__ import annotations

import numpy as np


def srgb_from_linear(c) -> np.ndarray:
    """Linear RGB (any shape) -> sRGB-encoded float32, both in [0, 1] (inputs are clipped first).

    Concretely out = 12.92 c for c <= 0.0031308, else 1.055 c^(1/2.4) - 0.055.
    """
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055).astype(np.float32)


def linear_from_srgb(c) -> np.ndarray:
    """sRGB-encoded values (any shape) -> linear float32, both in [0, 1]; the inverse of :func:`srgb_from_linear`.

    Concretely out = c / 12.92 for c <= 0.04045, else ((c + 0.055) / 1.055)^2.4.
    """
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4)).astype(np.float32)
