"""Realistic sample renderer: Mitsuba 3's path tracer, composited over a background via alpha.

The mesh carries its colours as the Mitsuba mesh attribute ``vertex_color`` (face colours are
turned into per-corner vertex colours on an unshared copy of the mesh, which also gives the
flat look of low-poly assets), read by a two-sided diffuse BSDF through a ``mesh_attribute``
texture. Light: a constant environment (``Light.ambient``) plus a directional light
(``Light.diffuse``); hidden emitters, box pixel filter, ``hdrfilm`` in RGBA so the alpha channel
is the (anti-aliased) coverage.

Camera conversion: :func:`renderers.reference.mitsuba.opencv_sensor`, the project's one OpenCV ->
Mitsuba sensor mapping (tested here: Mitsuba alpha vs the z-buffer mask with an off-centre
principal point, IoU > 0.95).

Colours: inputs are display sRGB; reflectances are converted to linear, and the linear
render is composited over the (linearised) background and encoded back to sRGB.

Variants: "scalar_rgb" (default; multi-threaded, no JIT warm-up) or an "llvm_*" one. libLLVM:
:mod:`renderers.llvm`, the project's one finder and probe. Before mitsuba is first imported,
``DRJIT_LIBLLVM_PATH`` is pointed at a working libLLVM when unset; an ``llvm_*`` variant JITs, so
it first needs the subprocess probe to pass (``RuntimeError`` with the fix otherwise, instead of
a bad libLLVM aborting the process). Scalar variants never JIT: importing drjit with LLVM 14 or
15 leaves them working, so they skip the probe.
"""

from __future__ import annotations

import math

import numpy as np

from renderers.llvm import configure_llvm_path, require_llvm
from renderers.reference.mitsuba import opencv_sensor
from vmr.data.render_fast import Light, composite, zbuffer_view
from vmr.data.srgb import linear_from_srgb, srgb_from_linear

DEFAULT_VARIANT = "scalar_rgb"
DEFAULT_SPP = 32


def _mitsuba(variant: str):
    """Import mitsuba (libLLVM chosen and, for a JIT variant, probed first) and select ``variant``."""
    if not isinstance(variant, str):
        raise TypeError(f"variant must be a Mitsuba variant name (str); got {type(variant).__name__}")
    if variant.startswith("llvm"):
        require_llvm(f"mitsuba variant {variant!r}")
    else:
        configure_llvm_path()
    try:
        import mitsuba as mi
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("render_mitsuba needs mitsuba: pip install 'vmr[drjit]' (mitsuba==3.9.*)") from e
    if variant not in mi.variants():
        raise ValueError(f"mitsuba variant {variant!r} is not available; available: {', '.join(mi.variants())}")
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def sensor_dict(K, R, t, size, spp: int, seed: int = 0) -> dict:
    """Mitsuba perspective sensor (dict) matching the OpenCV camera K, R, t for an (H, W) image (or S).

    The camera conversion is :func:`renderers.reference.mitsuba.opencv_sensor`'s; this adds the
    film (RGBA, box filter) and the sampler. ValueError for non-square pixels or skew. Needs a
    Mitsuba variant selected (:func:`render_mitsuba` does that first).
    """
    import mitsuba as mi  # a variant is set: render_mitsuba calls _mitsuba first

    h, w = (size, size) if np.isscalar(size) else (int(size[0]), int(size[1]))
    sensor = opencv_sensor(K, R, t, (h, w))
    return {
        "type": "perspective",
        **sensor,
        "near_clip": 0.01,
        "far_clip": 1000.0,
        "to_world": mi.ScalarTransform4f(sensor["to_world"]),
        "film": {"type": "hdrfilm", "width": w, "height": h, "pixel_format": "rgba", "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }


def _mesh(mi, vertices, faces, colors):
    kind, col = colors
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int64)
    col = linear_from_srgb(col)
    if kind == "face":  # unshare: each corner gets its face's colour, faces get flat normals
        v = v[f].reshape(-1, 3)
        vc = np.repeat(col, 3, axis=0)
        f = np.arange(len(v)).reshape(-1, 3)
        normals = False
    else:
        vc = col
        normals = True
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(
        {"type": "twosided",
         "bsdf": {"type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}}
    )
    mesh = mi.Mesh("animal", len(v), len(f), props=props, has_vertex_normals=normals)
    params = mi.traverse(mesh)
    float_t, uint_t = type(params["vertex_positions"]), type(params["faces"])
    params["vertex_positions"] = float_t(v.ravel())
    params["faces"] = uint_t(f.astype(np.uint32).ravel())
    params.update()
    mesh.add_attribute("vertex_color", 3, float_t(vc.astype(np.float32).ravel()))
    if normals:
        mesh.recompute_vertex_normals()
    return mesh


def render_mitsuba(vertices, faces, colors, K, R, t, size: int, light: Light | None = None,
                   background: np.ndarray | None = None, spp: int = DEFAULT_SPP, seed: int = 0,
                   variant: str = DEFAULT_VARIANT, max_depth: int = 4, with_mask: bool = True,
                   renderer: str = "auto") -> dict:  # fmt: skip
    """Path-trace one view of a mesh and composite it over ``background``.

    Args:
        vertices (V, 3), faces (F, 3): mesh in world space; colors: ("vertex", (V, 3)) or
            ("face", (F, 3)) display-sRGB, see :func:`vmr.data.render_fast.surface_colors`.
        K, R, t: OpenCV camera of the S x S image; size: S.
        light: ambient (environment radiance) + directional light strength and direction.
        background: (S, S, 3) sRGB in [0, 1] or None (black).
        spp: samples per pixel; seed: the sampler's seed (deterministic renders).

    Returns:
        dict with rgb (S, S, 3) float32 sRGB in [0, 1] (Mitsuba's), alpha (S, S) float32 (Mitsuba's
        coverage), and, when ``with_mask``, mask (S, S) bool and depth (S, S) from the exact
        z-buffer of the same mesh (the stored ground truth).
    """
    mi = _mitsuba(variant)
    hw = (int(size), int(size))
    light = light if light is not None else Light()
    d = np.asarray(light.direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(max_depth), "hide_emitters": True},
        "sensor": sensor_dict(K, R, t, hw, spp, seed),
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": float(light.ambient)}},
        "sun": {"type": "directional", "direction": (-d).tolist(),
                "irradiance": {"type": "rgb", "value": float(light.diffuse) * math.pi}},
        "animal": _mesh(mi, vertices, faces, colors),
    })  # fmt: skip
    img = np.array(mi.render(scene, seed=int(seed)), dtype=np.float32).reshape(hw[0], hw[1], 4)
    alpha = np.clip(img[..., 3], 0.0, 1.0)
    rgb_lin = np.clip(img[..., :3], 0.0, None)  # premultiplied by coverage (missed rays are 0)
    bg_lin = None if background is None else linear_from_srgb(background)
    out = {"rgb": srgb_from_linear(composite(rgb_lin, alpha, bg_lin)), "alpha": alpha}
    if with_mask:
        depth, index = zbuffer_view(vertices, faces, K, R, t, hw, renderer)
        out.update(mask=index >= 0, depth=depth, face_index=index)
    return out
