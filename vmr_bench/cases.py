"""Benchmark case builders: the same inputs for every backend (and for tests that want them).

A :class:`Case` holds ready-to-rasterize inputs: ``face_vertices`` (B, F, 3, 3), ``textures``
(B, F, T, 3), a :class:`renderers.RasterSettings` and a fixed random ``target`` (B, 4, H, W) for
the loss ``((rgba - target) ** 2).sum()``. One rasterize call gives both outputs the suite times:
the silhouette (alpha, "prod") and the textured RGB ("softmax"); the loss runs through both.

Standard cases (names as ``--cases`` accepts them):

- ``sphere1280-b8-{64,128,256}`` (and 512 on a GPU): icosphere level 3 (642 vertices, 1,280 faces), radius 0.7, weak
  perspective (scale 1, no shift, z_offset 3), 8 random rotations, R = 6 random surface textures.
- ``cow-b4-{128,256}``: Keenan Crane's spot cow (5,856 faces) from ``../shared/data/cow_mesh``,
  centred and scaled to radius 0.7, 4 random rotations, vertex colours looked up from its UV
  texture. Skipped with a message where the file is missing.
- ``sphere{1280,5120,20480,81920}-b1-256``: icosphere levels 3..6 at 256 px (face scaling).
- ``sphere1280-b1-{64,128,256,512}``: 1,280 faces, batch 1 (pixel scaling).

All use sigma = gamma = 1e-4, dist_eps = 1e-4 and a fixed seed per case.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

import renderers
from renderers import binning

COW_OBJ = Path(os.environ.get("VMR_COW_OBJ", Path(__file__).resolve().parents[2] / "shared/data/cow_mesh/cow.obj"))
RADIUS = 0.7  # mesh radius in NDC units: the object fills most of the frame with a margin
Z_OFFSET = 3.0  # depth of the object's centre: z in [2.3, 3.7], well inside near = 1, far = 100
TEXELS_PER_SIDE = 6  # R of the sphere's surface textures (36 texels a face)
SIGMA = GAMMA = 1e-4
DIST_EPS = 1e-4
SEED = 1234

# The two cases the targets are stated on; the dense baseline runs on them in full.
TARGET_CASES = ("sphere1280-b8-128", "cow-b4-256")


class CaseUnavailable(RuntimeError):
    """A case whose data is missing (the message says which file)."""


@dataclass
class Case:
    """Inputs of one benchmark case.

    Attributes:
        name: e.g. "sphere1280-b8-128".
        group: "standard", "faces" (face scaling) or "pixels" (pixel scaling); a case can be in
            several groups (``groups``).
        mesh: "icosphere" or "cow".
        faces, batch, image_size: F, B, S (square S x S images).
        texture_type: "surface" or "vertex".
        face_vertices: (B, F, 3, 3) float32 on ``device``.
        textures: (B, F, T, 3) same dtype and device.
        target: (B, 4, H, W) random in [0, 1], the loss target.
        settings: RasterSettings of the case.
    """

    name: str
    groups: tuple[str, ...]
    mesh: str
    faces: int
    batch: int
    image_size: int
    texture_type: str
    face_vertices: torch.Tensor
    textures: torch.Tensor
    target: torch.Tensor
    settings: renderers.RasterSettings
    meta: dict = field(default_factory=dict)

    @property
    def pixels(self) -> int:
        """Pixels per image (H * W)."""
        return self.settings.height * self.settings.width

    @property
    def images(self) -> int:
        return self.batch

    def leaves(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Fresh copies (face_vertices, textures) that require grad: one fwd + bwd's inputs."""
        return self.face_vertices.detach().clone().requires_grad_(True), self.textures.detach().clone().requires_grad_(True)

    def describe(self) -> dict:
        return {
            "name": self.name,
            "groups": list(self.groups),
            "mesh": self.mesh,
            "faces": self.faces,
            "batch": self.batch,
            "image_size": self.image_size,
            "pixels_per_image": self.pixels,
            "texture_type": self.texture_type,
            "texels_per_face": int(self.textures.shape[2]),
            "sigma": self.settings.sigma,
            "gamma": self.settings.gamma,
            "dist_eps": self.settings.dist_eps,
            "alpha_mode": self.settings.alpha_mode,
            "rgb_mode": self.settings.rgb_mode,
            "dtype": str(self.face_vertices.dtype).replace("torch.", ""),
            "device": str(self.face_vertices.device),
            **self.meta,
        }


@dataclass(frozen=True)
class CaseSpec:
    """What to build: a name and the builder's arguments (cheap; build with :func:`build`)."""

    name: str
    groups: tuple[str, ...]
    mesh: str  # "icosphere" or "cow"
    level: int  # icosphere subdivision level (ignored for the cow)
    batch: int
    image_size: int


def settings_for(image_size: int, texture_type: str) -> renderers.RasterSettings:
    return renderers.RasterSettings(
        image_size=image_size, sigma=SIGMA, gamma=GAMMA, dist_eps=DIST_EPS,
        alpha_mode="prod", rgb_mode="softmax", texture_type=texture_type,
    )  # fmt: skip


def icosphere_faces(level: int) -> int:
    return 20 * 4**level


def random_quaternions(n: int, generator: torch.Generator) -> torch.Tensor:
    """(n, 4) uniformly random rotations (normalized Gaussian 4-vectors), real part first."""
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


def _icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=level, radius=RADIUS)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


_COW_CACHE: dict = {}


def load_cow() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spot cow: vertices (V, 3) centred and scaled to radius 0.7, faces (F, 3), vertex colours (V, 3).

    Colours are the texture's bilinear samples at each vertex's UV. Raises :class:`CaseUnavailable`
    when the OBJ is missing.
    """
    if "cow" in _COW_CACHE:
        return _COW_CACHE["cow"]
    if not COW_OBJ.is_file():
        raise CaseUnavailable(f"cow mesh not found at {COW_OBJ} (is ../shared beside the repository? set VMR_COW_OBJ)")
    import trimesh

    m = trimesh.load(str(COW_OBJ), process=False, force="mesh")
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    v = v - (v.max(0) + v.min(0)) / 2
    v = v * (RADIUS / np.linalg.norm(v, axis=1).max())
    colours = None
    uv = getattr(m.visual, "uv", None)
    image = getattr(getattr(m.visual, "material", None), "image", None)
    if uv is not None and image is not None:
        img = torch.from_numpy(np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0).permute(2, 0, 1)
        uvs = torch.from_numpy(np.asarray(uv, dtype=np.float32)).view(1, -1, 1, 2)
        colours = renderers.textures.sample_uv_image(img.unsqueeze(0), uvs[0]).reshape(-1, 3).numpy()
    if colours is None:  # no texture: fixed random colours
        colours = np.random.default_rng(SEED).random((len(v), 3))
    _COW_CACHE["cow"] = (v, f, np.asarray(colours, dtype=np.float64))
    return _COW_CACHE["cow"]


def build(spec: CaseSpec, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32) -> Case:
    """Build a case's tensors (fixed seed per case name). Raises :class:`CaseUnavailable`."""
    gen = torch.Generator().manual_seed(SEED + sum(map(ord, spec.name)))
    if spec.mesh == "cow":
        v, f, colours = load_cow()
        texture_type = "vertex"
    elif spec.mesh == "icosphere":
        v, f = _icosphere(spec.level)
        colours = None
        texture_type = "surface"
    else:
        raise ValueError(f"CaseSpec.mesh={spec.mesh!r}: expected 'icosphere' or 'cow'")
    b = spec.batch
    verts = torch.from_numpy(v).expand(b, -1, -1)
    faces = torch.from_numpy(f)
    q = random_quaternions(b, gen)
    projected = renderers.cameras.weak_perspective(
        verts, torch.ones(b, dtype=torch.float64), torch.zeros(b, 2, dtype=torch.float64), q, z_offset=Z_OFFSET
    )
    fv = renderers.face_vertices(projected, faces)
    if texture_type == "vertex":
        tex = renderers.face_vertices(torch.from_numpy(colours).expand(b, -1, -1), faces)
    else:
        tex = torch.rand(b, f.shape[0], TEXELS_PER_SIDE**2, 3, generator=gen, dtype=torch.float64)
    settings = settings_for(spec.image_size, texture_type)
    target = torch.rand(b, 4, spec.image_size, spec.image_size, generator=gen, dtype=torch.float64)
    to = dict(device=device, dtype=dtype)
    return Case(
        name=spec.name, groups=spec.groups, mesh=spec.mesh, faces=int(f.shape[0]), batch=b,
        image_size=spec.image_size, texture_type=texture_type,
        face_vertices=fv.to(**to).contiguous(), textures=tex.to(**to).contiguous(),
        target=target.to(**to).contiguous(), settings=settings,
        meta={"vertices": int(v.shape[0]), "radius": RADIUS, "z_offset": Z_OFFSET, "camera": "weak_perspective",
              "seed": SEED},
    )  # fmt: skip


def relevant_pairs(case: Case, max_pairs_per_chunk: int = 20_000_000) -> int:
    """Exact number of pixel-face pairs whose pixel centre lies in the face's grown box (spec step 1).

    Counted with :func:`renderers.binning.enumerate_pairs` over chunks of faces so memory stays bounded.
    """
    fv = case.face_vertices.detach()
    ranges = binning.chunk_faces(binning.pair_counts(fv, case.settings), max_pairs_per_chunk)
    return sum(int(binning.enumerate_pairs(fv, case.settings, rng).pixel.numel()) for rng in ranges)


# ----------------------------------------------------------------------------------------------
# Case lists


def _merge(specs: list[CaseSpec]) -> list[CaseSpec]:
    """Drop duplicate names, merging their groups (a case shared by two scaling series runs once)."""
    out: dict[str, CaseSpec] = {}
    for s in specs:
        if s.name in out:
            old = out[s.name]
            out[s.name] = CaseSpec(s.name, tuple(dict.fromkeys(old.groups + s.groups)), s.mesh, s.level, s.batch,
                                   s.image_size)  # fmt: skip
        else:
            out[s.name] = s
    return list(out.values())


def _sphere(level: int, batch: int, size: int, group: str) -> CaseSpec:
    # One name per (faces, batch, size): the 1,280-face, 256 px point of the face series is the
    # pixel series' 256 px case, and runs once in both groups.
    return CaseSpec(f"sphere{icosphere_faces(level)}-b{batch}-{size}", (group,), "icosphere", level, batch, size)


def standard_specs(tiny: bool = False, device: str = "cpu") -> list[CaseSpec]:
    """Every case of the full suite (``tiny``: same structure at toy sizes, for the smoke test).

    On a GPU the standard group also has ``sphere1280-b8-512``, the largest of the SoftRas anchor
    sizes (``report.SOFTRAS_ANCHOR``); on a CPU its torch run alone would take most of a minute."""
    if tiny:
        return _merge(
            [_sphere(1, 2, s, "standard") for s in (16, 24)]
            + [CaseSpec("cow-b1-24", ("standard",), "cow", 0, 1, 24)]
            + [_sphere(lv, 1, 24, "faces") for lv in (1, 2)]
            + [_sphere(1, 1, s, "pixels") for s in (16, 24)]
        )
    return _merge(
        [_sphere(3, 8, s, "standard") for s in (64, 128, 256) + ((512,) if str(device).startswith("cuda") else ())]
        + [CaseSpec(f"cow-b4-{s}", ("standard",), "cow", 0, 4, s) for s in (128, 256)]
        + [_sphere(lv, 1, 256, "faces") for lv in (3, 4, 5, 6)]
        + [_sphere(3, 1, s, "pixels") for s in (64, 128, 256, 512)]
    )


def quick_specs() -> list[CaseSpec]:
    """A small subset with both target cases that runs in about a minute on a quiet 2-core CPU.

    The dense baseline is only estimated here (from a pixel subset), never run in full.
    """
    return _merge(
        [_sphere(3, 8, 64, "standard"), _sphere(3, 8, 128, "standard")]
        + [CaseSpec(f"cow-b{b}-{s}", ("standard",), "cow", 0, b, s) for b, s in ((1, 128), (4, 256))]
        + [_sphere(lv, 1, 128, "faces") for lv in (3, 4, 5)]
        + [_sphere(3, 1, s, "pixels") for s in (64, 128, 256)]
    )


def select(specs: list[CaseSpec], names: str | None) -> list[CaseSpec]:
    """Filter by a comma list of case names, groups ("standard", "faces", "pixels") or name prefixes."""
    if not names:
        return specs
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    out = [s for s in specs if any(w == s.name or w in s.groups or s.name.startswith(w) for w in wanted)]
    if not out:
        raise ValueError(f"--cases={names!r} matches no case; known: {', '.join(s.name for s in specs)}")
    return out


def dense_elements(case: Case) -> int:
    """B * H * W * F: the work of the naive dense formulation."""
    return case.batch * case.pixels * case.faces


def sqrt_threshold_pixels(case: Case) -> float:
    return math.sqrt(case.settings.threshold) * case.settings.scale / 2
