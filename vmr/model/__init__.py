"""vmr.model: the category reconstruction model (ACMR, Li et al. NeurIPS 2020, on CMR, Kanazawa et al. ECCV 2018).

Conventions, written down once for every module of the package (tests pin each):

Image coordinates
    The renderer's NDC has x right and y up; the shorter image side spans [-1, 1]
    (``shared/spec/soft-rasterizer.md``). ``F.grid_sample`` has y down and is always called with
    ``align_corners=False, padding_mode="border"``. An NDC point (x, y) of an H x W frame is the
    grid point g = (x s / W, -y s / H), s = min(H, W), in one function
    (``renderers.sampling.ndc_to_grid``; ``sample_at_ndc`` samples an image there). Keypoints,
    distance transforms and Chamfer points all go through it.

Texture flow
    A (B, 2, Huv, Wuv) map; channels (x right, y down) in grid units of the network's input crop:
    flow[b, :, r, c] is where in crop b the UV point of pixel (r, c) takes its colour.

UV map and texel table (:mod:`vmr.model.uv`)
    Phi(X) = (u, v), u = atan2(x, z) / pi, v = 2 arccos(y / |X|) / pi - 1, in grid units of the UV
    image (u = grid x, v = grid y: top row the +y pole, the seam at the back, phi = +-pi); a
    mirror x -> -x is u -> -u. The texel table (F, R^2, 2) is Phi at the renderer's texel centres
    (``renderers.textures.texel_barycentrics``) on the template projected onto the unit sphere.
    OBJ vt = ((u + 1) / 2, (1 - v) / 2); glTF TEXCOORD_0 the same image, origin top left.

Canonical frame (:mod:`vmr.model.template`)
    As the data loaders': +y up, head toward +z, the animal's left toward +x, symmetry plane
    x = 0. The template is an icosphere (level 3: 642 vertices, 1,280 faces) or a star-shaped mesh
    file; symmetric shapes are parametrised by their independent half (centre vertices x = 0).

Loss reductions (so that each weight means what it says)
    - mask: 1 - sum(p m) / sum(p + m - p m) per image, mean over the batch;
    - Laplacian: sum over vertices of ||L V||^2 (uniform L = I - A / deg, or cotangent), mean over
      the batch (``vmr.meshreg.laplacian_energy``);
    - ARAP: summed over directed edges, mean over the batch (``vmr.meshreg.arap_energy``);
    - keypoints: mean unsquared 2-D distance in NDC over visible keypoints;
    - texture-flow distance transform: mean over B F R^2.
    Each weighted term is logged.

Submodules import torch and the renderer's public API only (never a backend); this package's
import does nothing else, so ``import vmr.model`` stays cheap.
"""
