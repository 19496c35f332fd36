"""``CategoryModel``: the network, its shape bases, template and texel table as one module.

What training produces, ``vmr predict`` loads and ``vmr adapt`` tunes: images in, meshes,
cameras and textures out, on any renderer backend (the backend is a name handed to
:class:`renderers.MeshRenderer`; this module renders nothing itself).

Shape: ``verts = sum_i beta_i V_i + dV`` (:func:`vmr.model.network.compose_shape`). The bases
V_i are either one learned symmetric template (stage 1: its independent half is a parameter,
expanded by the template's mirror symmetry) or N_b frozen bases (stage 2, from K-means of
stage-1 reconstructions).

Keypoints on the mesh: before the canonical keypoint map exists they are template vertices
(``keypoint_vertices``, the vertices nearest the SfM keypoints); afterwards a face and
barycentric coordinates per keypoint (``keypoint_faces``, ``keypoint_barycentrics``), the same
surface point on every predicted mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from renderers.cameras import WeakPerspectiveCamera

from .keypoint_map import surface_points
from .network import ModelConfig, Prediction, ReconstructionNet, compose_shape
from .template import Symmetry, Template, expand_symmetric, half_of
from .uv import flow_to_texture, sample_uv_image, texel_uv_table


@dataclass
class Reconstruction:
    """What the model predicts for B images.

    verts (B, V, 3) canonical-frame shapes; base (B, V, 3) the same without dV (ARAP's reference);
    camera: :class:`WeakPerspectiveCamera` of batch B; texels (B, F, T, 2) the texture flow at the
    texel table (grid units of the input crop: where each texel takes its colour); prediction: the
    raw network outputs (beta, dV, flow, cam); table: the model's (F, T, 2) texel table.
    """

    verts: torch.Tensor
    base: torch.Tensor
    camera: WeakPerspectiveCamera
    texels: torch.Tensor
    prediction: Prediction
    table: torch.Tensor

    def texture(self, images: torch.Tensor) -> torch.Tensor:
        """(B, F, T, 3) surface texture: ``images`` (B, 3, S, S) sampled where the flow points."""
        return flow_to_texture(self.prediction.flow, images, self.table)


class CategoryModel(nn.Module):
    """The reconstruction model of one category.

    Args:
        config: the network's :class:`ModelConfig` (``num_vertices`` must match the template;
            ``symmetric_dv`` uses the template's symmetry).
        template: the :class:`Template` (its faces are every mesh's faces).
        texels_per_side: R of the renderer's surface textures (T = R * R texels a face).
        bases: (N_b, V, 3) frozen bases, or None for one learned template initialised at
            ``template.vertices`` (needs ``config.num_bases == 1`` and a symmetric template).
        z_offset: the weak-perspective camera's depth offset.
    """

    def __init__(self, config: ModelConfig, template: Template, texels_per_side: int = 4,
                 bases: torch.Tensor | None = None, z_offset: float = 10.0):  # fmt: skip
        super().__init__()
        if config.num_vertices != template.num_vertices:
            raise ValueError(f"ModelConfig.num_vertices={config.num_vertices} but the template has "
                             f"{template.num_vertices} vertices")  # fmt: skip
        if not isinstance(texels_per_side, int) or texels_per_side < 1:
            raise ValueError(f"texels_per_side={texels_per_side!r}: expected a positive int")
        sym = template.symmetry
        if config.symmetric_dv and sym is None:
            raise ValueError("ModelConfig.symmetric_dv=True needs a symmetric template")
        self.config = config
        self.texels_per_side = texels_per_side
        self.z_offset = float(z_offset)
        self.net = ReconstructionNet(config, sym if config.symmetric_dv else None)
        self.register_buffer("faces", template.faces.long().clone())
        self.register_buffer("template_vertices", template.vertices.float().clone())
        self.register_buffer("table", texel_uv_table(template, texels_per_side))
        self.symmetry = sym
        if sym is not None:
            for name in ("mirror", "centre", "half_index", "expand_index", "x_sign"):
                self.register_buffer(f"sym_{name}", getattr(sym, name).clone())
        if bases is None:
            if config.num_bases != 1:
                raise ValueError(f"a learned template needs ModelConfig.num_bases=1, got {config.num_bases}")
            if sym is None:
                raise ValueError("a learned template needs a symmetric template (its half is the parameter)")
            self.template_half = nn.Parameter(half_of(template.vertices.float()[None], sym)[0].clone())
            self.register_buffer("fixed_bases", None)
        else:
            bases = torch.as_tensor(bases, dtype=torch.float32)
            if bases.shape != (config.num_bases, template.num_vertices, 3):
                raise ValueError(f"bases: expected shape ({config.num_bases}, {template.num_vertices}, 3), "
                                 f"got {tuple(bases.shape)}")  # fmt: skip
            self.template_half = None
            self.register_buffer("fixed_bases", bases.clone())
        k = 0
        self.register_buffer("keypoint_vertices", torch.zeros(k, dtype=torch.long))
        self.register_buffer("keypoint_faces", torch.zeros(k, dtype=torch.long))
        self.register_buffer("keypoint_barycentrics", torch.zeros(k, 3))

    # ------------------------------------------------------------------ shape parts

    def current_symmetry(self) -> Symmetry | None:
        if self.symmetry is None:
            return None
        return Symmetry(*(getattr(self, f"sym_{n}") for n in ("mirror", "centre", "half_index", "expand_index",
                                                              "x_sign")))  # fmt: skip

    def bases(self) -> torch.Tensor:
        """(N_b, V, 3): the learned template (N_b = 1) or the frozen bases."""
        if self.fixed_bases is not None:
            return self.fixed_bases
        return expand_symmetric(self.template_half[None], self.current_symmetry())

    def set_keypoint_vertices(self, index: torch.Tensor) -> None:
        """(K,) template vertex per keypoint (-1: none); clears any keypoint-map points."""
        self.keypoint_vertices = torch.as_tensor(index, dtype=torch.long, device=self.faces.device).clone()
        self.keypoint_faces = self.keypoint_faces.new_zeros(0)
        self.keypoint_barycentrics = self.keypoint_barycentrics.new_zeros(0, 3)

    def set_keypoint_map(self, faces: torch.Tensor, barycentrics: torch.Tensor) -> None:
        """(K,) face and (K, 3) barycentrics per keypoint (face -1: none), from the canonical keypoint map."""
        self.keypoint_faces = torch.as_tensor(faces, dtype=torch.long, device=self.faces.device).clone()
        self.keypoint_barycentrics = torch.as_tensor(barycentrics, dtype=torch.float32,
                                                     device=self.faces.device).clone()  # fmt: skip

    @property
    def keypoint_source(self) -> str:
        """"map" (keypoint map), "vertices" (nearest template vertices) or "none"."""
        if self.keypoint_faces.numel():
            return "map"
        return "vertices" if self.keypoint_vertices.numel() else "none"

    def keypoints3d(self, verts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """verts (B, V, 3) -> keypoints (B, K, 3) on those meshes and defined (K,) bool.

        Concretely, from the map: ``out[b, k] = sum_c bary[k, c] verts[b, faces[face[k], c]]``;
        from vertices: ``out[b, k] = verts[b, vertex[k]]``. Undefined keypoints give zeros.
        """
        if self.keypoint_faces.numel():
            defined = self.keypoint_faces >= 0
            out = surface_points(verts, self.faces, self.keypoint_faces, self.keypoint_barycentrics)
        else:
            defined = self.keypoint_vertices >= 0
            out = verts.index_select(1, self.keypoint_vertices.clamp(min=0))
        return out * defined.to(verts.dtype)[None, :, None], defined

    # ------------------------------------------------------------------ prediction

    def forward(self, images: torch.Tensor) -> Reconstruction:
        """images (B, 3, S, S) in [0, 1] -> :class:`Reconstruction`."""
        pred = self.net(images)
        bases = self.bases()
        base = compose_shape(bases, pred.beta, torch.zeros_like(pred.dV))
        verts = base + pred.dV
        camera = WeakPerspectiveCamera.from_vector(pred.cam, z_offset=self.z_offset)
        texels = sample_uv_image(pred.flow, self.table)
        return Reconstruction(verts, base, camera, texels, pred, self.table)

    # ------------------------------------------------------------------ persistence

    def describe(self) -> dict:
        """What :func:`build_model` needs to rebuild this module (JSON-compatible)."""
        return {
            "config": self.config.to_dict(),
            "texels_per_side": self.texels_per_side,
            "z_offset": self.z_offset,
            "learned_template": self.fixed_bases is None,
            "symmetric_template": self.symmetry is not None,
        }


def build_model(description: dict, state: dict) -> CategoryModel:
    """Rebuild a :class:`CategoryModel` from :meth:`CategoryModel.describe` and its ``state_dict``."""
    cfg_dict = dict(description["config"])
    for key in ("uv_size", "init_quaternion"):
        if key in cfg_dict:
            cfg_dict[key] = tuple(cfg_dict[key])
    cfg = ModelConfig(**cfg_dict)
    verts = state["template_vertices"].float()
    faces = state["faces"].long()
    sym = None
    if description.get("symmetric_template", True) and "sym_mirror" in state:
        sym = Symmetry(*(state[f"sym_{n}"] for n in ("mirror", "centre", "half_index", "expand_index", "x_sign")))
    template = Template(verts, faces, sym)
    bases = None if description["learned_template"] else state["fixed_bases"].float()
    model = CategoryModel(cfg, template, int(description["texels_per_side"]), bases,
                          float(description.get("z_offset", 10.0)))  # fmt: skip
    # keypoint buffers change size: give them the stored shapes before loading
    for name in ("keypoint_vertices", "keypoint_faces", "keypoint_barycentrics"):
        setattr(model, name, torch.zeros_like(state[name]))
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
    return model
