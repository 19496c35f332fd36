"""Settings of one video adaptation (``vmr adapt``): :class:`AdaptConfig` and :class:`AdaptWeights`.

Defaults are the paper's (Li et al. 2020, appendix): windows of N_w = 50 frames, stride N_s = 10,
N_t = 40 Adam iterations per window, batch 8 on the CPU and 16 on a GPU, 4 camera hypotheses on
the first window, and the loss weights below, except the Laplacian (see :data:`LAPLACIAN_WEIGHT`)
and the learning rate (:data:`LEARNING_RATE`: 1e-5, the paper's 1e-4 is ``--lr 1e-4``).

Adam state carries over between windows (``carry_adam_state=True``): consecutive windows share
N_w - N_s = 40 of their 50 frames, so the gradient statistics of one window describe the next; a
fresh Adam would restart its bias correction every 40 steps, and Adam's first step moves every
parameter by about lr whatever its gradient (lr sign(g)), 40 such restarts on a 370-frame video.
``carry_adam_state=False`` gives a fresh optimiser per window (the weights carry over either way).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields

from vmr.model.objective import ObjectiveConfig

#: The paper's adaptation Laplacian weight (sum over vertices of |L V|^2, mean over the batch).
PAPER_LAPLACIAN_WEIGHT = 0.0006
# The trainer measured that the paper's Laplacian weight left spiky meshes and settled on
# Laplacian : mask = 0.3 : 3.0 = 0.1 (vmr.model.train.LAPLACIAN_WEIGHT: a spike of |L V| ~ 0.1 NDC
# balanced against the silhouette gradient of one boundary vertex). The same balance here, against
# the terms that pull vertices toward a silhouette (mask 0.1 + base-shape invariance 1.0), gives
# 0.1 x 1.1 = 0.11. Derived from the trainer's measurement, not measured on adaptation runs;
# ``AdaptWeights(laplacian=PAPER_LAPLACIAN_WEIGHT)`` (``--laplacian-weight 0.0006``) is the paper's.
LAPLACIAN_WEIGHT = 0.11

#: The paper's adaptation learning rate (Adam, every parameter).
PAPER_LEARNING_RATE = 1e-4
# Measured on the demo's video (shipped bird model, 70 frames, windows 20 / 10, 40 iterations,
# batch 8, drjit on the CPU; before -> after): at the paper's 1e-4 the predicted cameras of whole
# windows turned by about 150 degrees about the vertical (the bird seen from behind; mean rotation
# error to the ground truth 42 -> 119 degrees), PCK@0.1 0.338 -> 0.247; it happened within the first
# 10 iterations of a window also with the camera head frozen (the encoder's 13.5 M parameters, each
# moved by about lr per Adam step, turn the features), and a linear warm-up over the first 40
# iterations only delayed it (rotation error 92 degrees, PCK 0.321). At 1e-5 no window turned
# (rotation error 47 degrees), PCK 0.338 -> 0.457, interpolation J 0.542 -> 0.591, jitter 0.0023 ->
# 0.0018. One video and one model: ``--lr 1e-4`` is the paper's.
LEARNING_RATE = 1e-5

# The paper's base-shape invariance (not detached) is the default. Detaching it was measured on the
# demo's video at lr 1e-5 (vmr demo, before -> after): Chamfer 0.0959 -> 0.1009 (not detached:
# 0.1008), interpolation J 0.542 -> 0.534 (not detached: 0.591), PCK 0.338 -> 0.460 (0.457), camera
# rotation change 16.3 -> 6.7 deg / frame (12.3): no better shape and a worse J, so the flag stays off.
DETACH_BASE_INVARIANCE = False

# The coefficient anchor (vmr.adapt.anchor) is not the paper's and is off everywhere by default; this
# is the weight that measured best on the demo's video (shipped bird model, windows 20 / 10, 40 iterations,
# batch 8, lr 1e-5, drjit on the CPU; symmetric Chamfer untuned 0.0959): without the anchor 0.1011;
# at radius 0, weight 10 gave 0.0952 (J 0.543 -> 0.584, PCK 0.338 -> 0.473), 30 0.0955, 100 0.0957
# (J -> 0.559). Anchoring each frame to its own untuned coefficients (radius 0) kept their per-frame noise: jitter
# 0.00228 -> 0.00231 (without the anchor 0.0020); to their mean over frames n - 2 .. n + 2 (radius 2):
# Chamfer 0.0954, J 0.583, PCK 0.474, jitter 0.00162. On the Table 2 videos (vmr evaluate-video
# --coefficient-anchor 10) it lowered jitter everywhere but did not carry the Chamfer gain (horse 0.0503
# -> 0.0514, flamingo 0.1258 -> 0.1255, both above untuned) and cost J (DAVIS dog 0.532 -> 0.435), so it
# stays off. docs/demo_ablation.md has the tables.
COEFFICIENT_ANCHOR_WEIGHT = 10.0
ANCHOR_RADIUS = 2

BATCH_CPU = 8
BATCH_GPU = 16


@dataclass(frozen=True)
class AdaptWeights:
    """Weight of each adaptation loss; 0 switches a loss off (it is not computed then).

    mask: soft negative IoU with the frame's mask; texture: perceptual distance of the textured
    render inside the mask (shape and camera detached, as in training); laplacian, arap: the
    shape regularisers of :mod:`vmr.meshreg`; texture_invariance, base_invariance: the swap losses
    of :mod:`vmr.adapt.losses`; part: the part-correspondence loss (an optional module);
    coefficient_anchor: :mod:`vmr.adapt.anchor` (not the paper's: 0, off, by default; see
    :data:`COEFFICIENT_ANCHOR_WEIGHT` for what it measured).
    """

    mask: float = 0.1
    texture: float = 0.5
    laplacian: float = LAPLACIAN_WEIGHT
    arap: float = 2.0
    texture_invariance: float = 2.0
    part: float = 1.0
    base_invariance: float = 1.0
    coefficient_anchor: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"AdaptWeights.{f.name}: expected a finite number >= 0, got {v!r}")

    def active(self) -> dict[str, float]:
        """name -> weight of the losses that are on."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) > 0}


LOSS_NAMES = tuple(f.name for f in fields(AdaptWeights))


@dataclass(frozen=True)
class AdaptConfig:
    """Everything an adaptation depends on (saved in its checkpoint; a resume checks it).

    window_size, stride, iterations: N_w, N_s, N_t. batch_size: frames per iteration (None: 8 on
    the CPU, 16 on CUDA, fixed by :meth:`resolved`); a window with fewer trainable frames uses them
    all. camera_hypotheses: azimuths 360 k / n (k < n) tried on the first window (1: none).
    withhold_masks_every: frames whose index (the item's ``frame_index``) is 2 modulo this are
    never the target of any loss, and are scored (0: none withheld; 5 when the input masks are the
    ground truth, so that their score is not circular). detach_base_invariance: the base-shape
    invariance loss with the swapped shape and the camera detached (False, the paper's loss, by
    default: :data:`DETACH_BASE_INVARIANCE` says what detaching measured). carry_adam_state: the module
    docstring. display_size: side of each panel of the video (at least the input size).
    camera_lr_scale: the camera head's learning rate is ``lr * camera_lr_scale`` (1: the paper's,
    every parameter at ``lr``; 0: the head is frozen, the encoder under it still tuned).
    deform_lr_scale: the same for the per-vertex deformation head (dV), which carries the per-frame
    pose that the base-shape invariance takes out of the basis coefficients (not the paper's: 1).
    warmup_iterations: the learning rate ramps linearly from lr / W to lr over the run's first W
    iterations (0: the paper's constant lr; see :func:`vmr.adapt.adapt.lr_factor`).
    anchor_radius: the coefficient anchor's target is the untuned coefficients averaged over frames
    n - r .. n + r (:func:`vmr.adapt.anchor.temporal_mean`); used only when
    ``weights.coefficient_anchor > 0``.
    blend_windows: cross-fade each window's reported frames from the previous reporting window's
    prediction to its own (:func:`vmr.adapt.windows.fade_weights`; an addition, the default) instead
    of reporting the last window's alone (False), so that the reported meshes do not jump where the
    reporting window changes (docs/demo_ablation.md, tenth session).
    objective: the rendering and loss settings; with ``sigma`` None, the default sigma times the sharpness
    the model's training ended at (:func:`vmr.model.objective.trained_sigma_factor`).
    """

    window_size: int = 50
    stride: int = 10
    iterations: int = 40
    lr: float = LEARNING_RATE
    batch_size: int | None = None
    seed: int = 0
    weights: AdaptWeights = field(default_factory=AdaptWeights)
    camera_hypotheses: int = 4
    withhold_masks_every: int = 5
    detach_base_invariance: bool = DETACH_BASE_INVARIANCE
    carry_adam_state: bool = True
    camera_lr_scale: float = 1.0
    deform_lr_scale: float = 1.0
    warmup_iterations: int = 0
    anchor_radius: int = ANCHOR_RADIUS
    blend_windows: bool = True
    renderer: str = "auto"
    device: str = "cpu"
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    texture_size: tuple[int, int] = (128, 256)
    display_size: int = 128
    fps: float = 10.0

    def __post_init__(self):
        for name in ("window_size", "stride", "iterations", "camera_hypotheses", "display_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"AdaptConfig.{name}={v!r}: expected a positive integer")
        if self.stride > self.window_size:
            raise ValueError(f"AdaptConfig.stride={self.stride} > window_size={self.window_size}: windows would skip "
                             "frames")  # fmt: skip
        if self.batch_size is not None and (isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int)
                                            or self.batch_size < 1):  # fmt: skip
            raise ValueError(f"AdaptConfig.batch_size={self.batch_size!r}: expected a positive integer or None")
        w = self.withhold_masks_every
        if isinstance(w, bool) or not isinstance(w, int) or w < 0 or w == 1:
            raise ValueError(f"AdaptConfig.withhold_masks_every={w!r}: expected 0 (none) or an integer >= 2")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"AdaptConfig.lr={self.lr!r}: expected a number > 0")
        r = self.anchor_radius
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise ValueError(f"AdaptConfig.anchor_radius={r!r}: expected an integer >= 0")
        wu = self.warmup_iterations
        if isinstance(wu, bool) or not isinstance(wu, int) or wu < 0:
            raise ValueError(f"AdaptConfig.warmup_iterations={wu!r}: expected an integer >= 0")
        for name in ("camera_lr_scale", "deform_lr_scale"):
            c = getattr(self, name)
            if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c < 0:
                raise ValueError(f"AdaptConfig.{name}={c!r}: expected a finite number >= 0")
        if not isinstance(self.blend_windows, bool):
            raise ValueError(f"AdaptConfig.blend_windows={self.blend_windows!r}: expected True or False")
        if not isinstance(self.weights, AdaptWeights):
            raise TypeError(f"AdaptConfig.weights: expected AdaptWeights, got {type(self.weights).__name__}")
        if not isinstance(self.objective, ObjectiveConfig):
            raise TypeError(f"AdaptConfig.objective: expected ObjectiveConfig, got {type(self.objective).__name__}")
        if not self.weights.active():
            raise ValueError("AdaptConfig.weights: every loss weight is 0; nothing to optimise")
        if not (isinstance(self.fps, (int, float)) and self.fps > 0):
            raise ValueError(f"AdaptConfig.fps={self.fps!r}: expected a number > 0")
        ts = self.texture_size
        if not (isinstance(ts, (tuple, list)) and len(ts) == 2 and all(isinstance(s, int) and s >= 2 for s in ts)):
            raise ValueError(f"AdaptConfig.texture_size={ts!r}: expected (H, W), integers >= 2")
        object.__setattr__(self, "texture_size", tuple(ts))

    def resolved(self, device=None) -> AdaptConfig:
        """This config with ``batch_size`` fixed for ``device`` (default: ``self.device``) when it is None."""
        if self.batch_size is not None:
            return self
        import torch

        gpu = torch.device(device if device is not None else self.device).type == "cuda"
        return dataclasses.replace(self, batch_size=BATCH_GPU if gpu else BATCH_CPU)

    def is_withheld(self, frame_index: int) -> bool:
        """Whether the mask of the frame numbered ``frame_index`` is withheld from every loss."""
        return self.withhold_masks_every > 0 and frame_index % self.withhold_masks_every == 2

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @staticmethod
    def from_dict(d: dict) -> AdaptConfig:
        d = dict(d)
        known = {f.name for f in fields(AdaptConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"adaptation config: unknown fields {unknown}; known: {sorted(known)}")
        if isinstance(d.get("weights"), dict):
            d["weights"] = AdaptWeights(**d["weights"])
        if isinstance(d.get("objective"), dict):
            d["objective"] = ObjectiveConfig(**d["objective"])
        if "texture_size" in d:
            d["texture_size"] = tuple(d["texture_size"])
        return AdaptConfig(**d)


#: The :class:`AdaptConfig` fields that :func:`with_overrides` may set besides the loss weights, with
#: their types (a bool is given as 0 or 1).
OVERRIDABLE = {"lr": float, "camera_lr_scale": float, "deform_lr_scale": float, "warmup_iterations": int,
               "anchor_radius": int, "blend_windows": bool}  # fmt: skip


def with_overrides(config: AdaptConfig, spec: str) -> AdaptConfig:
    """``config`` changed by ``spec``, a comma list of NAME=VALUE: a loss weight of :class:`AdaptWeights`
    (``arap=0`` switches ARAP off) or one of :data:`OVERRIDABLE`. "" or "default" changes nothing.

    ValueError names a malformed pair, an unknown name or a bad value.
    """
    weights, changes = {}, {}
    for pair in (p.strip() for p in spec.split(",")):
        if pair in ("", "default"):
            continue
        name, sep, text = pair.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"{spec!r}: {pair!r} is not NAME=VALUE")
        if name not in LOSS_NAMES and name not in OVERRIDABLE:
            raise ValueError(f"{spec!r}: unknown name {name!r}; expected a loss ({', '.join(LOSS_NAMES)}) or one of "
                             f"{', '.join(OVERRIDABLE)}")  # fmt: skip
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{spec!r}: {name}={text!r} is not a number") from None
        if OVERRIDABLE.get(name) is int:
            if not value.is_integer():
                raise ValueError(f"{spec!r}: {name}={text!r} is not an integer")
            value = int(value)
        elif OVERRIDABLE.get(name) is bool:
            if value not in (0.0, 1.0):
                raise ValueError(f"{spec!r}: {name}={text!r} is not 0 or 1")
            value = bool(value)
        (weights if name in LOSS_NAMES else changes)[name] = value
    return dataclasses.replace(config, weights=dataclasses.replace(config.weights, **weights), **changes)
