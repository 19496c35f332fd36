"""``vmr train``: the single-view training chain of ACMR (stage 1 -> shape bases -> stage 2).

Stage 1 (the paper's CMR column): one learned symmetric template, symmetric dV with an L2
penalty; mask, texture, flow-DT, Laplacian and keypoint losses, plus CMR's camera loss against the
SfM cameras during a warm-up. Keypoints are the template vertices nearest the SfM keypoints.
Bases: the stage-1 network reconstructs the training images and K-means groups the meshes into
N_b bases (``bases_from="images"``, the paper's), or groups the mean mesh of each identity of the
collection (``"identities"``, an addition: each animal's poses averaged first, so that the bases
span animals rather than poses such as a bird's wing phases; it reads the collection's identity
labels, never a camera or mesh). Stage 2 (ACMR): the stage-1 weights (but the basis and
deformation heads, whose shapes change), the bases frozen; a warm-up without dV and ARAP with the camera loss on, then the
canonical keypoint map is computed and everything trains (asymmetric dV, ARAP, keypoints from the
map, recomputed every epoch on at most ``keypoint_map_images`` images).

Camera supervision comes only from the collection's 2-D keypoints (orthographic SfM and keypoint
reprojection): the reader is opened with ``ground_truth=False``, so the renderer's cameras and
meshes never reach a loss.

The self-supervised setting (``supervision="self"``, UMR's stage 1: no keypoints, no SfM, no bases)
is stage 1 alone with :data:`SELF_WEIGHTS`: mask, texture, flow DT and UMR's texture cycle (the flow
must send each visible texel where the camera projects it, which is what ties the camera to the
image without keypoints), Laplacian and the dV penalty; no keypoint, ARAP or camera loss. Symmetry
is built in (symmetric template and dV, as in the keypoint chain). The template starts as the unit
icosphere, the camera scale at the masks' median extent; every ``template_update_epochs`` epochs
the template is replaced by the mean predicted shape of at most ``mean_shape_images`` training
images, and the dV head's bias is shifted by minus that mean deformation, so the predictions are
unchanged at the swap and the dV penalty measures the distance from the new mean shape. Between
swaps the template also trains by gradient (``self_template_gradient``; UMR moves it by the swaps
only, which measured worse at toy scale). UMR's semantic-part consistency (SCOPS) and a
multi-hypothesis camera are not part of it.

Every run is a pure function of its config: the batch of step s is drawn by a generator seeded by
(seed, stage, s), so a run resumed from a checkpoint ends where the uninterrupted run ends (bit for
bit on a backend that is deterministic on the device). Checkpoints are written atomically every
``save_every`` steps, at the end of each phase and on Ctrl-C.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmr.checkpoint import RESUME_HINT, atomic_torch_save, check_config, interrupt_guard, load_checkpoint
from vmr.errors import Interrupted
from vmr.io.jsonsafe import json_safe

from .curves import plot_curves
from .images import ImageSet, load_images
from .losses import LossWeights, combine_losses
from .model import CategoryModel, build_model
from .network import ModelConfig, StageFlags
from .objective import Objective, ObjectiveConfig, default_sigma
from .template import icosphere_template
from .validation import evaluate_images

STAGES = ("stage1", "stage2")
# The paper's Laplacian weight (0.0008 on the sum over vertices of |L V|^2) left the meshes spiky in a
# bird run (4k + 4k steps at 64 px: the weighted term was ~0.002 against a mask term of ~1.1, the
# learned template's energy 0.69 against the icosphere's 0.13). 0.3 balances a spike of |L V| ~ 0.1 NDC
# against the mask gradient of one boundary vertex; LossWeights keeps the paper's value.
LAPLACIAN_WEIGHT = 0.3
# Adam moves a parameter by at most ~lr a step, so at lr 1e-4 the stage-1 template's vertices travel
# <= 0.1 unit in 1k steps: on schedules far shorter than CMR's (~75k steps) the template stays the
# initial ellipsoid (a 1.5k-step bird run moved no vertex more than 0.19). The template's vertices
# therefore get their own rate; the network keeps ``lr``.
TEMPLATE_LR = 1e-3
# The self-supervised setting's weights (issue 13, after UMR's stage 1): mask 3, texture 3, flow DT 3,
# texture cycle 0.5; Laplacian and dV penalty as the keypoint chain's stage 1.
SELF_WEIGHTS = LossWeights(mask=3.0, texture=3.0, flow_dt=3.0, texture_cycle=0.5, laplacian=LAPLACIAN_WEIGHT,
                           deform=10.0, keypoint=0.0, arap=0.0, camera=0.0)  # fmt: skip
SUPERVISIONS = ("keypoints", "self")
STAGE2_KEYPOINTS = ("map", "vertices")
BASES_FROM = ("images", "identities")


def check_step_schedule(name: str, steps) -> None:
    """Refuse a malformed step schedule (``TrainConfig.lr_steps``, ``sigma_steps``) with a message that
    names the field and the problem."""
    if not isinstance(steps, tuple):
        raise ValueError(f"TrainConfig.{name}={steps!r}: expected a tuple of (fraction, factor) pairs")
    last = 0.0
    for pair in steps:
        ok = isinstance(pair, tuple) and len(pair) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in pair)
        if not ok:
            raise ValueError(f"TrainConfig.{name}: {pair!r} is not a (fraction, factor) pair of numbers")
        fraction, factor = pair
        if not last < fraction < 1.0:
            raise ValueError(f"TrainConfig.{name}: fraction {fraction!r} must lie in (0, 1) and above the one "
                             f"before it ({last!r})")  # fmt: skip
        if not factor > 0:
            raise ValueError(f"TrainConfig.{name}: factor {factor!r} must be > 0")
        last = fraction


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved in every checkpoint; a resume checks it).

    Sizes: ``stage1_steps``; ``stage2_steps`` split warm-up : full by ``stage2_warmup`` (the
    paper's 1 : 1); ``stage1_camera_warmup`` the fraction of stage 1 with the camera loss.
    ``batch_size`` is the global batch (split over processes under torchrun).
    ``init_model``: a model file stage 2 starts from instead of this run's stage-1 output (only with
    the stages ``("stage2",)``): a stage-1 model goes through K-means as usual; a stage-2 model keeps
    its bases and is trained on from its weights (its warm-up runs again). Its network settings
    (encoder, norm, stem_pool, uv_size, texels_per_side) must equal the run's.
    ``supervision``: "keypoints" (the chain above) or "self" (stage 1 alone with ``self_weights``,
    the template replaced by the mean prediction every ``template_update_epochs`` epochs, 0: never;
    see the module docstring); ``stage2_keypoints``: where stage 2's full phase takes the 3-D
    keypoints from, "map" (the canonical keypoint map, the paper's) or "vertices" (stage 1's
    nearest template vertices, as in the warm-up; an ablation); ``stage2_lr``: Adam's rate for the
    network in stage 2 (None: ``lr``; a CPU continuation of the quadruped blew up ARAP at 3e-4 and
    not at 1e-4, ``docs/model_results.md``); ``self_template_gradient``: the self-supervised template is also
    trained by gradient (at ``template_lr``) between the swaps, as the keypoint chain's is (False:
    the swaps alone move it, UMR's rule; at toy scale that measured worse, ``docs/model_results.md``).
    ``lr_steps``: a step schedule of the network's rate inside each stage, ``((fraction, factor), ...)``
    with fractions increasing in (0, 1): from step ``round(fraction * steps)`` of the stage on, the rate
    is :func:`stage_lr` times ``factor`` (:func:`scheduled_lr`); the template keeps ``template_lr``.
    () is a constant rate. ``((0.8, 1 / 3),)`` is the CPU quadruped's 3e-4 -> 1e-4 for the last 20 %
    (``docs/model_results.md``, eighteenth session: +0.03 held-out mask IoU).
    ``sigma_steps``: the same form of schedule for the silhouette's and texture's sharpness sigma in stage 1
    (the factor multiplies ``objective.sigma``, :func:`scheduled_sigma`); stage 2 and everything after run
    at the factor stage 1 ended with, since the shapes were fitted at that sharpness. The soft silhouette at
    the default sigma grows a 64 px mesh's outline by about a pixel, so a long stage 1 learns slivers that
    it fills in; ``((0.72, 0.25),)`` is sigma / 4 for the last 28 % (``docs/model_results.md``, 22nd session).
    """

    data: str = ""
    renderer: str = "auto"
    device: str = "cpu"
    seed: int = 0
    batch_size: int = 16
    lr: float = 1e-4
    template_lr: float = TEMPLATE_LR
    encoder: str = "resnet18"
    norm: str = "group"
    stem_pool: bool = True
    uv_size: tuple[int, int] = (64, 128)
    texels_per_side: int = 4
    template_subdivisions: int = 3
    num_bases: int = 8
    bases_from: str = "images"
    stage1_steps: int = 2000
    stage2_steps: int = 2000
    stage2_warmup: float = 0.5
    stage1_camera_warmup: float = 0.2
    flip_prob: float = 0.5
    stage1_weights: LossWeights = field(default_factory=lambda: LossWeights(arap=0.0, laplacian=LAPLACIAN_WEIGHT))
    stage2_weights: LossWeights = field(default_factory=lambda: LossWeights(deform=0.0, laplacian=LAPLACIAN_WEIGHT))
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    keypoint_map_images: int = 1000
    save_every: int = 200
    val_every: int = 500
    val_images: int = 256
    limit_images: int | None = None
    init_model: str = ""
    supervision: str = "keypoints"
    self_weights: LossWeights = field(default_factory=lambda: SELF_WEIGHTS)
    template_update_epochs: int = 5
    mean_shape_images: int = 1000
    self_template_gradient: bool = True
    stage2_keypoints: str = "map"
    stage2_lr: float | None = None
    lr_steps: tuple[tuple[float, float], ...] = ()
    sigma_steps: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        for name in ("batch_size", "save_every", "val_every", "val_images", "texels_per_side", "num_bases",
                     "keypoint_map_images", "mean_shape_images"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{name}={v!r}: expected a positive integer")
        for name in ("stage1_steps", "stage2_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"TrainConfig.{name}={v!r}: expected an integer >= 0")
        for name in ("stage2_warmup", "stage1_camera_warmup", "flip_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"TrainConfig.{name}={v!r}: expected a number in [0, 1]")
        if not isinstance(self.stem_pool, bool):
            raise ValueError(f"TrainConfig.stem_pool={self.stem_pool!r}: expected True or False")
        if self.stage2_keypoints not in STAGE2_KEYPOINTS:
            raise ValueError(f"TrainConfig.stage2_keypoints={self.stage2_keypoints!r}: expected one of {STAGE2_KEYPOINTS}")
        if self.bases_from not in BASES_FROM:
            raise ValueError(f"TrainConfig.bases_from={self.bases_from!r}: expected one of {BASES_FROM}")
        if self.supervision not in SUPERVISIONS:
            raise ValueError(f"TrainConfig.supervision={self.supervision!r}: expected one of {SUPERVISIONS}")
        e = self.template_update_epochs
        if isinstance(e, bool) or not isinstance(e, int) or e < 0:
            raise ValueError(f"TrainConfig.template_update_epochs={e!r}: expected an integer >= 0 (0: never)")
        used = {k: v for k, v in self.self_weights.active().items() if k in ("keypoint", "arap", "camera")}
        if used:
            raise ValueError(f"TrainConfig.self_weights: the self-supervised setting has no keypoint, ARAP or "
                             f"camera loss, got {used}")  # fmt: skip
        for name in ("lr", "template_lr") + (("stage2_lr",) if self.stage2_lr is not None else ()):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or not math.isfinite(v):
                raise ValueError(f"TrainConfig.{name}={v!r}: expected a number > 0")
        check_step_schedule("lr_steps", self.lr_steps)
        check_step_schedule("sigma_steps", self.sigma_steps)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        d = dict(d)
        d["uv_size"] = tuple(d.get("uv_size", (64, 128)))
        for key in ("lr_steps", "sigma_steps"):
            if isinstance(d.get(key), (list, tuple)):
                d[key] = tuple(tuple(p) if isinstance(p, (list, tuple)) else p for p in d[key])
        for key in ("stage1_weights", "stage2_weights", "self_weights"):
            if key in d and isinstance(d[key], dict):
                d[key] = LossWeights(**d[key])
        if isinstance(d.get("objective"), dict):
            d["objective"] = ObjectiveConfig(**d["objective"])
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"training config: unknown fields {unknown}; known: {sorted(known)}")
        return TrainConfig(**d)


# ------------------------------------------------------------------------------ batches


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


class BatchPlan:
    """Which images (and flips) step s of a stage uses: a function of (seed, stage, s) only.

    Images are visited in a fresh random order each epoch; ``indices(s)`` takes positions
    [s B, (s + 1) B) of the concatenated epoch orders.
    """

    def __init__(self, n: int, batch_size: int, seed: int, stage: int, flip_prob: float):
        self.n, self.b, self.seed, self.stage, self.flip_prob = n, batch_size, seed, stage, flip_prob
        self._perms: dict[int, torch.Tensor] = {}

    def _perm(self, epoch: int) -> torch.Tensor:
        if epoch not in self._perms:
            if len(self._perms) > 4:
                self._perms.clear()
            g = torch.Generator().manual_seed(_seed(self.seed, self.stage, 1, epoch))
            self._perms[epoch] = torch.randperm(self.n, generator=g)
        return self._perms[epoch]

    def indices(self, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        pos = torch.arange(step * self.b, (step + 1) * self.b)
        idx = torch.stack([self._perm(int(p) // self.n)[int(p) % self.n] for p in pos])
        g = torch.Generator().manual_seed(_seed(self.seed, self.stage, 2, step))
        flip = torch.rand(self.b, generator=g) < self.flip_prob
        return idx, flip

    def epoch_of(self, step: int) -> int:
        return (step * self.b) // self.n


# ------------------------------------------------------------------------------ SfM start


def sfm_start(images: ImageSet, template, progress: bool = True) -> dict:
    """Cameras and 3-D keypoints of the training images by orthographic SfM; the template on their hull.

    Returns {"cameras": (N, 7) (scale, tx, ty, quaternion), "keypoints3d": (K, 3), "valid": (N,) bool,
    "vertices": (V, 3) the template placed on the keypoints' hull, "keypoint_vertices": (K,) the
    template vertex nearest each keypoint, "residual": RMS reprojection error (NDC)}.
    """
    from .sfm import structure_from_motion, template_on_hull

    if not images.keypoint_names:
        raise ValueError(f"category {images.category!r} has no keypoints: the keypoint-supervised chain needs them")
    kp = images.keypoints
    visible = (kp[..., 2] > 0.5) & images.has_keypoints[:, None]
    t0 = time.time()
    result = structure_from_motion(kp[..., :2].double(), visible, images.keypoint_names, images.category,
                                   flip_permutation=images.flip)  # fmt: skip
    cams = result.camera.to_vector().float()
    verts = template_on_hull(template.vertices.double(), result.keypoints.double()).float()
    nearest = torch.cdist(result.keypoints.float(), verts).argmin(dim=1)
    if progress:
        print(f"SfM: {len(kp)} images, {int(result.valid.sum())} valid, residual {result.residual:.4f} NDC, "
              f"{time.time() - t0:.1f} s")  # fmt: skip
    return {"cameras": cams, "keypoints3d": result.keypoints.float(), "valid": result.valid,
            "vertices": verts, "keypoint_vertices": nearest, "residual": float(result.residual)}  # fmt: skip


def mask_start(images: ImageSet, template) -> dict:
    """The self-supervised setting's start (no keypoints, no SfM): the template as given and the
    camera scale at which it spans the masks' median extent.

    Returns {"cameras": (0, 7), "keypoints3d": (0, 3), "valid": (N,) True, "vertices": (V, 3),
    "keypoint_vertices": (0,), "residual": None, "init_scale": median over images of
    mask_box_side / (2 max |template x, y|)} (:func:`vmr.eval.keypoints.mask_box_side`: NDC units).
    """
    from vmr.eval.keypoints import mask_box_side

    side = mask_box_side(images.masks)
    side = side[side > 0]
    if side.numel() == 0:
        raise ValueError(f"category {images.category!r}: every training mask is empty")
    radius = float(template.vertices[:, :2].abs().max())
    return {"cameras": torch.zeros(0, 7), "keypoints3d": torch.zeros(0, 3), "valid": torch.ones(len(images), dtype=torch.bool),
            "vertices": template.vertices.float().clone(), "keypoint_vertices": torch.zeros(0, dtype=torch.long),
            "residual": None, "init_scale": float(side.median()) / (2 * radius)}  # fmt: skip


def camera_targets(cameras: torch.Tensor, index: torch.Tensor, flip: torch.Tensor) -> torch.Tensor:
    """(B, 7) SfM cameras of a batch; a mirrored image gets the mirrored camera."""
    from renderers.cameras import WeakPerspectiveCamera

    cam = cameras[index]
    mirrored = WeakPerspectiveCamera.from_vector(cam).mirror().to_vector()
    return torch.where(flip[:, None], mirrored, cam)


# ------------------------------------------------------------------------------ stages


@dataclass(frozen=True)
class Phase:
    """A run of steps with one set of trained parts and loss weights."""

    name: str
    start: int
    end: int
    flags: StageFlags
    weights: LossWeights
    keypoints: str  # "vertices" | "map" | "none"


def stage_phases(cfg: TrainConfig, stage: str) -> list[Phase]:
    if cfg.supervision == "self":
        if stage != "stage1":
            raise ValueError(f"the self-supervised setting has stage1 only, not {stage!r}")
        n = cfg.stage1_steps
        return [Phase("main", 0, n, StageFlags(), cfg.self_weights, "none")] if n > 0 else []
    if stage == "stage1":
        n = cfg.stage1_steps
        w = int(round(n * cfg.stage1_camera_warmup))
        main = dataclasses.replace(cfg.stage1_weights, camera=0.0)
        return [p for p in (Phase("warmup", 0, w, StageFlags(), cfg.stage1_weights, "vertices"),
                            Phase("main", w, n, StageFlags(), main, "vertices")) if p.end > p.start]  # fmt: skip
    n = cfg.stage2_steps
    w = int(round(n * cfg.stage2_warmup))
    warm = dataclasses.replace(cfg.stage2_weights, arap=0.0)
    full = dataclasses.replace(cfg.stage2_weights, camera=0.0)
    return [p for p in (Phase("warmup", 0, w, StageFlags(use_deform=False), warm, "vertices"),
                        Phase("full", w, n, StageFlags(), full, cfg.stage2_keypoints)) if p.end > p.start]  # fmt: skip


def new_stage1_model(cfg: TrainConfig, start: dict) -> CategoryModel:
    template = icosphere_template(cfg.template_subdivisions)
    template = dataclasses.replace(template, vertices=start["vertices"].float())
    scale = float(start["init_scale"]) if "init_scale" in start else float(start["cameras"][:, 0].median())
    mcfg = ModelConfig(encoder=cfg.encoder, norm=cfg.norm, num_bases=1, num_vertices=template.num_vertices,
                       uv_size=tuple(cfg.uv_size), symmetric_dv=True, init_scale=scale,
                       stem_pool=cfg.stem_pool)  # fmt: skip
    torch.manual_seed(_seed(cfg.seed, 0, 0))
    model = CategoryModel(mcfg, template, cfg.texels_per_side)
    model.set_keypoint_vertices(start["keypoint_vertices"])
    return model


def new_stage2_model(cfg: TrainConfig, stage1: CategoryModel, bases: torch.Tensor) -> CategoryModel:
    from .template import Template

    mcfg = dataclasses.replace(stage1.config, num_bases=int(bases.shape[0]), symmetric_dv=False)
    template = Template(stage1.template_vertices.cpu(), stage1.faces.cpu(), stage1.current_symmetry())
    torch.manual_seed(_seed(cfg.seed, 1, 0))
    model = CategoryModel(mcfg, template, stage1.texels_per_side, bases=bases.cpu())
    own = model.net.state_dict()
    carried = {k: v for k, v in stage1.net.state_dict().items()
               if not k.startswith(("basis.", "deform.")) and k in own and own[k].shape == v.shape}  # fmt: skip
    model.net.load_state_dict(carried, strict=False)
    model.set_keypoint_vertices(stage1.keypoint_vertices.cpu())
    return model


def stage2_start_path(cfg: TrainConfig, out: Path) -> Path:
    """``cfg.init_model`` if set, else ``out/stage1.model.pt``; FileNotFoundError saying how to make it when absent."""
    path = Path(cfg.init_model) if cfg.init_model else out / "stage1.model.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: stage 2 starts from stage 1's model file; run stage 1 first "
                                f"(--stages stage1) or name a model file (--init-model)")
    return path


def stage2_start_model(cfg: TrainConfig, out: Path, device) -> CategoryModel:
    """The model stage 2 starts from: ``cfg.init_model`` if set, else ``out/stage1.model.pt``."""
    from .io import load_model

    path = stage2_start_path(cfg, out)
    model = load_model(path, device)
    check_network_settings(model, cfg, path)
    return model


def check_network_settings(model: CategoryModel, cfg: TrainConfig, path) -> None:
    """ValueError naming each network setting (encoder, norm, uv_size, texels_per_side, stem_pool) in which
    the model loaded from ``path`` differs from ``cfg``."""
    have = {"encoder": model.config.encoder, "norm": model.config.norm, "uv_size": tuple(model.config.uv_size),
            "texels_per_side": model.texels_per_side, "stem_pool": model.config.stem_pool}  # fmt: skip
    want = {"encoder": cfg.encoder, "norm": cfg.norm, "uv_size": tuple(cfg.uv_size),
            "texels_per_side": cfg.texels_per_side, "stem_pool": cfg.stem_pool}  # fmt: skip
    differ = {k: (have[k], want[k]) for k in have if have[k] != want[k]}
    if differ:
        raise ValueError(f"{path}: its network settings differ from the run's (model, run): {differ}")


@torch.no_grad()
def reconstruct_all(model: CategoryModel, images: ImageSet, device, batch_size: int = 64) -> torch.Tensor:
    """(N, V, 3) shapes the model predicts for every image (eval mode, no flips)."""
    was = model.training
    model.eval()
    out = []
    for s in range(0, len(images), batch_size):
        idx = torch.arange(s, min(s + batch_size, len(images)))
        out.append(model(images.batch(idx, device=device)["image"]).verts.cpu())
    model.train(was)
    return torch.cat(out)


def kmeans_bases(shapes: torch.Tensor, k: int, seed: int) -> torch.Tensor:
    """(N, V, 3) shapes -> (k', V, 3) K-means centres (k' <= k: empty clusters dropped), seeded."""
    from scipy.cluster.vq import kmeans2

    n, v, _ = shapes.shape
    k = min(k, n)
    data = shapes.reshape(n, -1).double().numpy()
    centres, labels = kmeans2(data, k, minit="++", seed=int(seed))
    used = np.unique(labels)
    return torch.as_tensor(centres[used], dtype=torch.float32).reshape(len(used), v, 3)


def group_means(shapes: torch.Tensor, groups: list[str]) -> torch.Tensor:
    """(N, V, 3) shapes and N labels -> (G, V, 3): the mean shape of each label, labels in sorted order.

    Concretely, out[g] = mean of shapes[n] over the n with groups[n] == sorted(set(groups))[g]. With
    one label per animal, each mean averages that animal's poses, so K-means of the means groups
    identities rather than poses.
    """
    if len(groups) != shapes.shape[0]:
        raise ValueError(f"{shapes.shape[0]} shapes but {len(groups)} group labels")
    names = sorted(set(groups))
    index = torch.as_tensor([names.index(g) for g in groups])
    sums = torch.zeros(len(names), *shapes.shape[1:], dtype=shapes.dtype).index_add_(0, index, shapes)
    return sums / torch.bincount(index, minlength=len(names)).to(shapes.dtype).view(-1, 1, 1)


@torch.no_grad()
def update_keypoint_map(model: CategoryModel, objective: Objective, images: ImageSet, device, limit: int,
                        seed: int, batch_size: int = 32) -> None:  # fmt: skip
    """Recompute the canonical keypoint map on at most ``limit`` training images; set it on ``model``.

    Each image votes, for each visible annotated keypoint, for the texels whose predicted flow lands
    near that keypoint and that the z-buffer sees (:meth:`Objective.texel_visibility`).
    """
    from .keypoint_map import KeypointMap

    was = model.training
    model.eval()
    g = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(images), generator=g)[: min(limit, len(images))]
    kmap = KeypointMap(len(images.keypoint_names), model.faces.shape[0], model.table.shape[1], images.size,
                       device=device)  # fmt: skip
    for s in range(0, len(order), batch_size):
        batch = images.batch(order[s:s + batch_size], device=device)
        rec = model(batch["image"])
        visible = objective.texel_visibility(model, rec)
        kp = batch["keypoints"] * batch["has_keypoints"][:, None, None]
        kmap.accumulate(rec.texels, visible, kp)
    faces, bary = kmap.finalize()
    model.set_keypoint_map(faces, bary)
    model.train(was)


@torch.no_grad()
def replace_template_by_mean(model: CategoryModel, images: ImageSet, device, limit: int, seed: int) -> float:
    """UMR's template update: the learned template becomes the mean predicted shape of at most
    ``limit`` training images (:func:`reconstruct_all`: eval mode, no flips), and the dV head's bias
    moves by minus the mean deformation, so that every prediction is unchanged (to float rounding).
    Returns the largest vertex move of the template.

    Concretely, with m = half(mean_n V_n) - template_half (the mean of the independent half of the
    symmetric dV, whose head predicts exactly that half): template_half += m and
    deform.linear.bias -= m.flatten(); the mirrored side follows through the symmetry, the centre
    plane keeps x = 0.
    """
    from .template import half_of

    if model.template_half is None or model.symmetry is None or not model.config.symmetric_dv:
        raise ValueError("the template update needs a stage-1 model (a learned symmetric template, symmetric dV)")
    g = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(images), generator=g)[: min(limit, len(images))]
    mean_shape = reconstruct_all(model, images.subset(order), device).double().mean(0, keepdim=True)
    half = half_of(mean_shape, model.current_symmetry())[0].to(model.template_half.device)
    m = (half - model.template_half.double()).to(model.template_half.dtype)
    model.template_half.add_(m)
    bias = model.net.deform.linear.bias
    bias.sub_(m.reshape(-1).to(bias.dtype))
    return float(m.norm(dim=-1).max())


# ------------------------------------------------------------------------------ the loop


class Logger:
    """CSV (``log.csv``), TensorBoard scalars (``tensorboard/``) when the package is installed."""

    def __init__(self, out: Path, enabled: bool = True):
        self.path = out / "log.csv"
        self.enabled = enabled
        self.tb = None
        if enabled:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # TensorBoard is optional: the CSV has every scalar
                self.tb = None
            else:
                self.tb = SummaryWriter(str(out / "tensorboard"))

    def log(self, stage: str, step: int, values: dict) -> None:
        if not self.enabled:
            return
        new = not self.path.exists()
        with open(self.path, "a", newline="") as fh:
            w = csv.writer(fh)
            if new:
                w.writerow(["stage", "step", "key", "value"])
            w.writerows([stage, step, k, f"{v:.6g}"] for k, v in values.items())
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{stage}/{k}", v, step)

    def plot(self) -> None:
        """Draw the log so far into ``curves.png`` beside it (:func:`vmr.model.curves.plot_curves`); a figure
        that fails is a warning, never the end of a training run."""
        if not self.enabled:
            return
        try:
            plot_curves(self.path, self.path.with_name("curves.png"))
        except Exception as exc:  # noqa: BLE001 (matplotlib's errors are many; the CSV keeps every value)
            warnings.warn(f"{self.path.with_name('curves.png')} not drawn ({type(exc).__name__}: {exc}); "
                          f"`vmr curves {self.path.parent}` draws it later", stacklevel=2)  # fmt: skip

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


@dataclass
class Context:
    cfg: TrainConfig
    out: Path
    device: torch.device
    train: ImageSet
    val: ImageSet
    start: dict
    progress: bool = True
    rank: int = 0
    world: int = 1
    logger: Logger | None = None
    callback: object = None  # called as callback(stage, step, logged) after every step


def _checkpoint(ctx: Context, stage: str, step: int, model: CategoryModel, optimizer, extra: dict) -> Path:
    path = ctx.out / f"{stage}.ckpt.pt"
    if ctx.rank == 0:
        atomic_torch_save({
            "version": 1, "config": ctx.cfg.to_dict(), "stage": stage, "step": step,
            "model_description": model.describe(), "model": model.state_dict(),
            "optimizer": optimizer.state_dict(), "start": ctx.start, **extra,
        }, path)  # fmt: skip
    return path


def stage_lr(cfg: TrainConfig, stage: str) -> float:
    """The network's Adam rate in ``stage``: ``cfg.stage2_lr`` in stage 2 where set, else ``cfg.lr``."""
    return cfg.stage2_lr if stage == "stage2" and cfg.stage2_lr is not None else cfg.lr


def scheduled_lr(cfg: TrainConfig, stage: str, step: int, total: int) -> float:
    """The network's rate for the update that takes ``stage`` from ``step`` to ``step + 1`` of ``total``:
    :func:`stage_lr` times the factor of the last ``cfg.lr_steps`` entry with ``round(fraction * total)
    <= step`` (1 before the first). A function of the step alone, so a resumed run gets the same rates."""
    return stage_lr(cfg, stage) * _schedule_factor(cfg.lr_steps, step, total)


def _schedule_factor(steps: tuple[tuple[float, float], ...], step: int, total: int) -> float:
    """The factor of the last (fraction, factor) entry with ``round(fraction * total) <= step``; 1 before the first."""
    factor = 1.0
    for fraction, f in steps:
        if step >= int(round(fraction * total)):
            factor = f
    return factor


def scheduled_sigma(cfg: TrainConfig, stage: str, step: int, total: int) -> float:
    """The factor on ``cfg.objective``'s sigma for the update from ``step`` of ``total`` in ``stage``: stage 1
    follows ``cfg.sigma_steps`` as :func:`scheduled_lr` follows ``lr_steps``; later stages keep the factor stage
    1 ended with (the schedule's last, 1 without one). A function of the step alone, so resuming is exact."""
    if stage != "stage1":
        return cfg.sigma_steps[-1][1] if cfg.sigma_steps else 1.0
    return _schedule_factor(cfg.sigma_steps, step, total)


def restart_factor(restart: dict | None, step: int) -> float:
    """The rate factor of the update from ``step`` in a run restarted from weights (``restart``: {"step": k,
    "ramp": n}, see :func:`restart_state`): (step - k + 1) / n for the n updates from step k, 1 after (and
    without a restart). A fresh Adam's first updates move every weight by about the full rate whatever its
    gradient, so the restarted run ramps the rate up while the moments fill."""
    if not restart:
        return 1.0
    done = step - int(restart["step"])
    return 1.0 if done < 0 else min(1.0, (done + 1) / int(restart["ramp"]))


def make_optimizer(model: CategoryModel, cfg: TrainConfig, stage: str = "stage1") -> torch.optim.Adam:
    """Adam over every parameter: :func:`stage_lr`, but ``cfg.template_lr`` for a learned template."""
    lr = stage_lr(cfg, stage)
    template = [] if model.template_half is None else [model.template_half]
    ids = {id(p) for p in template}
    groups = [{"params": [p for p in model.parameters() if id(p) not in ids], "lr": lr}]
    if template:
        groups.append({"params": template, "lr": cfg.template_lr})
    return torch.optim.Adam(groups, lr=lr)


def run_stage(ctx: Context, stage: str, model: CategoryModel, resume: dict | None = None) -> CategoryModel:
    """Train ``model`` through the phases of ``stage``; resumes from ``resume`` (a checkpoint dict)."""

    cfg, device = ctx.cfg, ctx.device
    model.to(device)
    base_objective = Objective(cfg.objective, model, ctx.train.size, device)
    objective = base_objective
    optimizer = make_optimizer(model, cfg, stage)
    step = 0
    restart = None
    if resume is not None:
        if resume.get("optimizer") is not None:  # None: restarted from weights, a fresh Adam
            optimizer.load_state_dict(resume["optimizer"])
        step = int(resume["step"])
        restart = resume.get("restart")
    phases = stage_phases(cfg, stage)
    total = phases[-1].end if phases else 0
    plan = BatchPlan(len(ctx.train), cfg.batch_size, cfg.seed, STAGES.index(stage), cfg.flip_prob)
    if ctx.rank == 0 and ctx.progress:
        print(f"{stage}: {total} steps on {len(ctx.train)} images, renderer {objective.renderer_name}, "
              f"device {device}, batch {cfg.batch_size}")  # fmt: skip
    bar = tqdm(total=total, initial=step, desc=stage, disable=not ctx.progress or ctx.rank != 0, dynamic_ncols=True)
    last_map_epoch = None if resume is None else resume.get("keypoint_map_epoch")
    last_template_epoch = None if resume is None else resume.get("template_epoch")
    updates_template = cfg.supervision == "self" and model.template_half is not None
    if updates_template and not cfg.self_template_gradient:  # moved by replace_template_by_mean only
        model.template_half.requires_grad_(False)

    def save() -> Path:  # the loop's current step and epochs (read when called)
        extra = {"keypoint_map_epoch": last_map_epoch, "template_epoch": last_template_epoch, "restart": restart}
        return _checkpoint(ctx, stage, step, model, optimizer, extra)
    with interrupt_guard() as guard:
        try:
            for phase in phases:
                if step >= phase.end:
                    continue
                model.net.set_stage(phase.flags)
                net = model
                if ctx.world > 1:  # parameters frozen in this phase are left out of DDP's buckets
                    ids = [device.index] if device.type == "cuda" else None
                    net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=True)
                model.train()
                while step < phase.end:
                    guard.check()  # a Ctrl-C is honoured here, between whole steps
                    sharpness = scheduled_sigma(cfg, stage, step, total)
                    if objective.sigma != base_objective.sigma * sharpness:
                        objective = base_objective.sharpened(sharpness)
                    epoch = plan.epoch_of(step)
                    if phase.keypoints == "map" and last_map_epoch != epoch:
                        update_keypoint_map(model, objective, ctx.train, device, cfg.keypoint_map_images,
                                            seed=_seed(cfg.seed, 3, epoch))  # fmt: skip
                        last_map_epoch = epoch
                    e = cfg.template_update_epochs
                    if updates_template and e and epoch > 0 and epoch % e == 0 and last_template_epoch != epoch:
                        moved = replace_template_by_mean(model, ctx.train, device, cfg.mean_shape_images,
                                                         seed=_seed(cfg.seed, 5, epoch))  # fmt: skip
                        last_template_epoch = epoch
                        if ctx.logger is not None:
                            ctx.logger.log(stage, step, {"template_update_max_move": moved})
                    idx, flip = plan.indices(step)
                    if ctx.world > 1:
                        share = cfg.batch_size // ctx.world
                        idx, flip = idx[ctx.rank * share:(ctx.rank + 1) * share], flip[ctx.rank * share:(ctx.rank + 1) * share]
                    batch = ctx.train.batch(idx, flip, device)
                    target = None
                    if phase.weights.camera > 0:
                        target = camera_targets(ctx.start["cameras"].to(device), batch["index"], batch["flip"])
                    rec = net(batch["image"])
                    terms, extras = objective.terms(model, rec, batch, phase.weights, target)
                    loss, logged = combine_losses(terms, phase.weights)
                    if not math.isfinite(logged["total"]):
                        raise FloatingPointError(f"{stage} step {step}: loss is {logged['total']} ({logged})")
                    ramp = restart_factor(restart, step)
                    rate = scheduled_lr(cfg, stage, step, total) * ramp
                    optimizer.param_groups[0]["lr"] = rate  # group 0 is the network (make_optimizer)
                    if len(optimizer.param_groups) > 1:  # group 1: the learned template
                        optimizer.param_groups[1]["lr"] = cfg.template_lr * ramp
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    step += 1
                    bar.update(1)
                    bar.set_postfix({k: f"{v:.3g}" for k, v in logged.items()}, refresh=False)
                    if ctx.callback is not None:
                        ctx.callback(stage, step, logged)
                    if ctx.logger is not None and (step % 10 == 0 or step == phase.end):
                        ctx.logger.log(stage, step, {**logged, "phase_" + phase.name: 1.0, "lr": rate,
                                                     "sigma": objective.sigma})  # fmt: skip
                    if step % cfg.val_every == 0 or step == total:
                        metrics = evaluate_images(model, objective, ctx.val, device, limit=cfg.val_images)
                        if ctx.logger is not None:
                            ctx.logger.log(stage, step, {f"val_{k}": v for k, v in metrics.items()})
                            ctx.logger.plot()
                        if ctx.rank == 0 and ctx.progress:
                            tqdm.write(f"{stage} step {step}: " + ", ".join(f"{k} {v:.3f}" for k, v in metrics.items()))
                    if step % cfg.save_every == 0 or step == phase.end:
                        save()
        except KeyboardInterrupt:
            if guard.forced:  # a second Ctrl-C may land mid-update: keep the last whole checkpoint
                raise
            raise TrainingInterrupted(save(), step, guard.signal) from None
        finally:
            bar.close()
    return model


class TrainingInterrupted(Interrupted):
    """Ctrl-C during training: the checkpoint at ``path`` was written; ``--resume`` continues it
    (the command line prints the message and exits 130, or 143 for SIGTERM)."""

    def __init__(self, path: Path, step: int | None = None, signum: int | None = None):
        super().__init__(f"interrupted; checkpoint saved to {path}; run the same command with --resume to continue",
                         checkpoint=path, step=step, signum=signum)  # fmt: skip
        self.path = path


# ------------------------------------------------------------------------------ the chain


RESUMABLE_CHANGES = ("stage1_steps", "stage2_steps", "save_every", "val_every", "device", "renderer")


def _resume_state(ctx: Context, stage: str) -> dict | None:
    """The checkpoint of ``stage`` in the output folder, if any, checked against the current config.

    The step counts may grow (a resumed run extends), the device and backend may change; any other
    differing field is refused with its name and both values.
    """
    path = ctx.out / f"{stage}.ckpt.pt"
    if not path.exists():
        return None
    state = load_checkpoint(path, map_location="cpu", hint=RESUME_HINT)
    stored = TrainConfig.from_dict(state["config"]).to_dict()
    check_config(stored, ctx.cfg.to_dict(), RESUMABLE_CHANGES, source=str(path))
    return state


RESTART_RAMP = 200


def weights_step(meta: dict, path) -> tuple[str, int]:
    """(stage, step) that the weights loaded from ``path`` reached: a checkpoint's stage and step, an
    exported checkpoint's (:func:`vmr.model.io.export_weights`) or a stage's final model file's stage and
    step count; ValueError when the file records neither."""
    stage = meta.get("stage")
    step = meta.get("step", meta.get("steps"))
    if stage not in STAGES or step is None:
        raise ValueError(f"{path}: the file records no training stage and step (meta {dict(meta)}); restart from a "
                         f"training checkpoint, a stage's model file or one written by vmr.model.io.export_weights")
    return stage, int(step)


def check_restart(cfg: TrainConfig, path, stages, out: Path, ramp: int = RESTART_RAMP) -> tuple[str, int, CategoryModel]:
    """(stage, step, model) of a restart from the weights in ``path`` (a model file or checkpoint), checked
    before anything is read or written: the file records its stage and step (:func:`weights_step`), the
    stage is the first of ``stages``, ``out`` holds no checkpoint of it, the network settings equal
    ``cfg``'s and the step is within the stage's steps."""
    from .io import load_model

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--restart-from {str(path)!r}: no such model file or checkpoint")
    if isinstance(ramp, bool) or not isinstance(ramp, int) or ramp < 1:
        raise ValueError(f"restart ramp {ramp!r}: expected a positive number of steps")
    model = load_model(path)
    stage, step = weights_step(model.meta, path)
    if stage != stages[0]:
        raise ValueError(f"{path}: weights of {stage}, but the run starts with {stages[0]}: restart with "
                         f"--stages {','.join(STAGES[STAGES.index(stage):])}")  # fmt: skip
    if (out / f"{stage}.ckpt.pt").exists():
        raise ValueError(f"{out / f'{stage}.ckpt.pt'} exists: continue it with --resume, or restart into another --out")
    check_network_settings(model, cfg, path)
    total = getattr(cfg, f"{stage}_steps")
    if step > total:
        raise ValueError(f"{path}: {stage} weights at step {step}, past the run's {total} {stage} steps "
                         f"(--{stage}-steps)")  # fmt: skip
    return stage, step, model


def restart_state(cfg: TrainConfig, path, model: CategoryModel, step: int, start: dict, images: ImageSet,
                  ramp: int = RESTART_RAMP) -> dict:  # fmt: skip
    """The state that continues ``model`` (the weights :func:`check_restart` loaded from ``path``) from
    ``step`` as a resume continues a checkpoint, but with a fresh Adam state and the rate ramped up over
    ``ramp`` updates (:func:`restart_factor`): for a run whose checkpoint (with the optimiser state) is
    lost and whose fp16 weights survive. The run differs from the uninterrupted one.
    Concretely, state = {"step": step, "model_description", "model": the weights in float32,
    "optimizer": None, "start": ``start``, "restart": {"from": str(path), "step": step, "ramp": ramp}}."""
    want = len(images.keypoint_names) if cfg.supervision == "keypoints" else None
    have = int(model.keypoint_vertices.numel())
    if want is not None and have != want:
        raise ValueError(f"{path}: weights with {have} keypoints, the collection has {want} ({images.category})")
    return {"step": step, "model_description": model.describe(), "model": model.state_dict(), "optimizer": None,
            "start": start, "keypoint_map_epoch": None, "template_epoch": None,
            "restart": {"from": str(path), "step": step, "ramp": ramp}}  # fmt: skip


def _run_and_record(ctx: Context, stage: str, model: CategoryModel, state: dict | None, summary: dict) -> CategoryModel:
    """Train ``stage``, write ``OUT/{stage}.model.pt`` (rank 0) and put its validation and time in ``summary``."""
    from .io import save_model

    t0 = time.time()
    model = run_stage(ctx, stage, model, state)
    seconds = time.time() - t0
    steps = getattr(ctx.cfg, f"{stage}_steps")
    objective = Objective(ctx.cfg.objective, model, ctx.train.size, ctx.device)
    objective = objective.sharpened(scheduled_sigma(ctx.cfg, stage, steps, steps))  # the sigma the stage ended at
    if ctx.rank == 0:
        save_model(ctx.out / f"{stage}.model.pt", model,
                   {"stage": stage, "steps": steps, "image_size": ctx.train.size, "data": ctx.cfg.data,
                    "category": ctx.train.category, "keypoint_names": list(ctx.train.keypoint_names),
                    "sigma_factor": objective.sigma / default_sigma(ctx.train.size)})  # fmt: skip
    summary["stages"][stage] = {**evaluate_images(model, objective, ctx.val, ctx.device), "seconds": seconds}
    return model


def distributed_setup(device: str) -> tuple[int, int, torch.device]:
    """(rank, world size, device) of this process; under ``torchrun`` (WORLD_SIZE > 1) the process
    group is initialised (NCCL on CUDA, gloo on the CPU) and each rank takes GPU LOCAL_RANK."""
    import os

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, torch.device(device)
    dist = torch.distributed
    dev = torch.device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size(), dev


def train(cfg: TrainConfig, out, stages=None, resume: bool = False, progress: bool = True,
          callback=None, restart_from=None, restart_ramp: int = RESTART_RAMP) -> dict:  # fmt: skip
    """Run ``stages`` of the chain into ``out``; returns a summary (also ``out/summary.json``).

    ``stages``: None for the supervision's whole chain (("stage1", "stage2") with keypoints,
    ("stage1",) self-supervised).

    Writes ``out/{stage}.ckpt.pt`` (full checkpoints), ``out/{stage}.model.pt`` (weights for
    :func:`vmr.model.io.load_model`), ``out/log.csv``, ``out/curves.png`` (the log drawn at each
    validation), ``out/tensorboard/``, ``out/summary.json``.
    Under ``torchrun`` each rank takes an equal share of every global batch and rank 0 writes.
    ``callback(stage, step, logged)`` runs after every optimiser step (progress hooks, tests).
    ``restart_from``: a model file or checkpoint whose weights the first of ``stages`` continues from the
    step they reached, with a fresh Adam state (:func:`restart_state`; not with ``resume``: the run's
    checkpoints carry the restart on, so later chunks resume exactly).
    """
    rank, world, device = distributed_setup(cfg.device)
    if cfg.batch_size % world:
        raise ValueError(f"TrainConfig.batch_size={cfg.batch_size} is not divisible by the {world} processes")
    out = Path(out)
    if not cfg.data:
        raise ValueError("TrainConfig.data: the training collection's folder is required (--data)")
    for folder in cfg.data.split(","):
        if not Path(folder.strip()).is_dir():
            raise FileNotFoundError(f"--data {folder.strip()!r}: no such collection folder")
    if stages is None:
        stages = ("stage1",) if cfg.supervision == "self" else STAGES
    for s in stages:
        if s not in STAGES:
            raise ValueError(f"stage {s!r}: expected one of {STAGES}")
    if cfg.supervision == "self" and tuple(stages) != ("stage1",):
        raise ValueError(f"the self-supervised setting (supervision='self') is stage 1 alone (no bases, no keypoint "
                         f"map): run --stages stage1, not {tuple(stages)}")  # fmt: skip
    if cfg.init_model and tuple(stages) != ("stage2",):
        raise ValueError(f"TrainConfig.init_model={cfg.init_model!r} starts stage 2: run the stages ('stage2',) "
                         f"alone (--stages stage2), not {tuple(stages)}")
    if cfg.init_model and not Path(cfg.init_model).is_file():
        raise FileNotFoundError(f"TrainConfig.init_model={cfg.init_model!r}: no such model file")
    if restart_from is not None and (resume or cfg.init_model):
        raise ValueError("--restart-from starts the run from its weights: not with --resume (which continues OUT's "
                         "checkpoints) or --init-model")  # fmt: skip
    if restart_from is not None:
        restart = check_restart(cfg, restart_from, tuple(stages), out, restart_ramp)
    elif tuple(stages) == ("stage2",) and not resume:
        stage2_start_path(cfg, out)
    # the network's settings are checked (ModelConfig's rules) before anything is read or written
    ModelConfig(encoder=cfg.encoder, norm=cfg.norm, num_bases=cfg.num_bases, uv_size=tuple(cfg.uv_size),
                stem_pool=cfg.stem_pool)  # fmt: skip
    t0 = time.time()
    train_set = load_images(cfg.data, "train", cfg.limit_images, progress, groups=cfg.bases_from == "identities")
    val_set = load_images(cfg.data, "val", cfg.val_images, progress)
    out.mkdir(parents=True, exist_ok=True)
    if rank == 0:
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    template = icosphere_template(cfg.template_subdivisions)
    states = {s: _resume_state(Context(cfg, out, device, train_set, val_set, {}), s) if resume else None
              for s in STAGES}  # fmt: skip
    existing = next((st for st in states.values() if st is not None), None)
    if existing is not None:
        start = existing["start"]
    elif cfg.supervision == "self":
        start = mask_start(train_set, template)
    else:
        start = sfm_start(train_set, template, progress and rank == 0)
    start.setdefault("image_size", train_set.size)
    ctx = Context(cfg, out, device, train_set, val_set, start, progress, rank, world, Logger(out, rank == 0),
                  callback)  # fmt: skip
    if restart_from is not None:
        stage, step, weights = restart
        states[stage] = restart_state(cfg, restart_from, weights, step, start, train_set, restart_ramp)
        if rank == 0 and progress:
            print(f"{stage}: restarting from {restart_from} at step {states[stage]['step']} with a fresh Adam state "
                  f"(rate ramped up over {restart_ramp} steps)")  # fmt: skip
    summary = {"config": cfg.to_dict(), "sfm_residual": start["residual"], "stages": {}}
    if restart_from is not None:
        summary["restart"] = states[stage]["restart"]
    model = None
    try:
        if "stage1" in stages:
            st = states["stage1"]
            if st is not None:
                model = build_model(st["model_description"], st["model"])
            else:
                model = new_stage1_model(cfg, start)
            model = _run_and_record(ctx, "stage1", model, st, summary)
        if "stage2" in stages:
            st = states["stage2"]
            if st is not None:
                model = build_model(st["model_description"], st["model"])
            else:
                if model is None:
                    model = stage2_start_model(cfg, out, device)
                if model.fixed_bases is None:
                    shapes = reconstruct_all(model.to(device), train_set, device)
                    if cfg.bases_from == "identities":
                        shapes = group_means(shapes, train_set.groups)
                    bases = kmeans_bases(shapes, cfg.num_bases, _seed(cfg.seed, 4))
                    model = new_stage2_model(cfg, model.cpu(), bases)
                else:
                    model = model.cpu().train()
            model = _run_and_record(ctx, "stage2", model, st, summary)
    finally:
        ctx.logger.close()
    summary["seconds"] = time.time() - t0
    summary = json_safe(summary)
    if rank == 0:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
