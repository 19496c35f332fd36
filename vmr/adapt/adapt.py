"""Online adaptation of a trained :class:`vmr.model.CategoryModel` to one video (Li et al. 2020, Sec. 3.3).

:func:`adapt` tunes every parameter of the model on sliding windows of the video
(:mod:`vmr.adapt.windows`): per window N_t Adam iterations, each on a batch of the window's frames
drawn by a generator seeded by (seed, window, iteration), with the losses of
:class:`vmr.adapt.config.AdaptWeights`: the single-view terms of :class:`vmr.model.objective.Objective`
(mask, texture, Laplacian, ARAP), the swap losses of :mod:`vmr.adapt.losses` over a random
derangement of the batch, and an optional part-correspondence loss (:class:`PartLoss`, a seam for
``vmr.adapt.parts``). The weights carry from window to window (and Adam's state, see
:mod:`vmr.adapt.config`). A BatchNorm model is tuned in ``train()`` mode (its batch statistics
then come from 8-16 frames of one video: the paper's failure case); every prediction is made in
``eval()`` mode.

Camera hypotheses: before the first window the model's predicted camera is rotated about the
canonical +y axis by n azimuths 360 k / n; the azimuth whose silhouettes best match the first
window's masks (mean hard IoU over its trainable frames) is kept as a per-video offset applied to
every later prediction (a model trained on images of one category may see a video from behind).
Concretely the offset camera of a prediction (s, t, q) is (s, t, q * q_y(a)), q_y(a) the rotation
by a about +y: the mesh is turned by a in its canonical frame before the predicted camera sees it.

Frames whose masks are withheld (``AdaptConfig.withhold_masks_every``) are never in a batch: no
loss ever targets them (mask, texture, swaps, parts), the part loss gets them marked so
(:attr:`WindowContext.targets`), the hypotheses are scored without them, and they are scored
afterwards.

Predictions kept for the outputs, per frame: "before" (the untuned model, no offset) and "after"
(the model at the end of the frame's reporting window, the last that contains it, with the
offset; with ``blend_windows`` a cross-fade from the previous reporting window's model to that one
over the frames it reports, :func:`vmr.adapt.windows.fade_weights` and
:meth:`FramePredictions.blend`): verts (N, V, 3), camera vector (N, 7) (the offset applied), beta
(N, N_b), texture flow (N, 2, H_uv, W_uv).

Checkpoints: ``out/adapt.ckpt.pt`` is written atomically after every window (model, Adam state,
offset, the predictions so far, the log). ``resume=True`` continues after the last finished window;
since every batch and every derangement is a function of (seed, window, iteration) only, a resumed
run ends with the result of an uninterrupted one (bit for bit on a backend deterministic on the
device). Ctrl-C is honoured between iterations: the last window checkpoint stands and
:class:`AdaptInterrupted` says how to resume (the unfinished window is redone).

Time budget: ``adapt(..., time_budget=T)`` checks the clock before every iteration; once T seconds
have passed since the call began, the current window ends early (its frames are still predicted
and its checkpoint written) and every later window runs no iteration (its frames are predicted by
the weights as they are). Each window's log entry says how many iterations ran of those planned
and whether the budget cut it; :attr:`AdaptResult.budget` sums it up. A run cut by its budget is
not the run that N_t iterations per window would have made (a resume does not redo cut windows).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from tqdm import tqdm

from renderers.cameras import WeakPerspectiveCamera
from vmr.checkpoint import RESUME_HINT, atomic_torch_save, check_config, interrupt_guard, load_checkpoint
from vmr.errors import CheckpointError, Interrupted
from vmr.model.camera_offset import azimuth_quaternion, with_camera_offset
from vmr.model.losses import LossWeights
from vmr.model.model import CategoryModel, Reconstruction
from vmr.model.network import StageFlags
from vmr.model.objective import Objective, trained_sigma_factor

from .anchor import coefficient_anchor_loss, temporal_mean
from .config import AdaptConfig
from .losses import base_invariance_loss, derangement, texture_invariance_loss
from .windows import Window, fade_weights, reporting_windows, sliding_windows

CHECKPOINT = "adapt.ckpt.pt"
#: Settings that may differ on resume: where it runs and what is drawn of the result.
RESUMABLE_CHANGES = ("device", "renderer", "display_size", "fps", "texture_size")
PREDICTION_CHUNK = 16
# The objective's loss names that adaptation uses (its other terms stay off).
OBJECTIVE_TERMS = ("mask", "texture", "laplacian", "arap")


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


# ------------------------------------------------------------------------------ inputs


@dataclass
class VideoFrames:
    """The frames of one video in memory (CPU).

    images (N, 3, S, S) float32 in [0, 1]; masks (N, S, S) float32 {0, 1}; frame_indices (N,) the
    items' ``frame_index`` (their position when an item has none, -1); names N output file stems
    (default the items' ``id``); crop_boxes (N, 4) and frame_sizes (N, 2) from the items.
    """

    images: torch.Tensor
    masks: torch.Tensor
    frame_indices: list[int]
    names: list[str]
    crop_boxes: torch.Tensor
    frame_sizes: torch.Tensor

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def size(self) -> int:
        return int(self.images.shape[-1])

    @staticmethod
    def from_items(items: Sequence[dict], names: Sequence[str] | None = None) -> VideoFrames:
        """Stack :class:`vmr.data.types.DatasetItem` s (a reader or a list of its items)."""
        items = [items[i] for i in range(len(items))]
        if not items:
            raise ValueError("video_items: the video has no frame")
        for key in ("image", "mask", "crop_box", "frame_size"):
            if key not in items[0]:
                raise ValueError(f"video_items: items lack {key!r} (expected vmr.data DatasetItems)")
        shapes = {tuple(it["image"].shape) for it in items}
        if len(shapes) != 1:
            raise ValueError(f"video_items: frames of several sizes {sorted(shapes)}; crop them to one size S")
        images = torch.stack([it["image"].float() for it in items])
        if images.dim() != 4 or images.shape[1] != 3 or images.shape[2] != images.shape[3]:
            raise ValueError(f"video_items: expected (3, S, S) images, got {tuple(images.shape[1:])}")
        masks = torch.stack([it["mask"].float().reshape(images.shape[2:]) for it in items])
        indices = [int(it.get("frame_index", -1)) for it in items]
        indices = [p if f < 0 else f for p, f in enumerate(indices)]
        names = list(names) if names is not None else [str(it.get("id", f"{p:05d}")) for p, it in enumerate(items)]
        if len(names) != len(items):
            raise ValueError(f"names: {len(names)} names for {len(items)} frames")
        if len(set(names)) != len(names):
            raise ValueError("names: the frames' output names are not unique")
        return VideoFrames(images, masks, indices, names, torch.stack([it["crop_box"].float() for it in items]),
                           torch.stack([it["frame_size"].long() for it in items]))  # fmt: skip


# ------------------------------------------------------------------------------ the part-loss seam


@dataclass
class WindowContext:
    """What a window-level loss sees when a window starts (:meth:`PartLoss.begin_window`).

    window: the :class:`Window`; images (N_w, 3, S, S) and masks (N_w, S, S) of its frames on the
    device; targets (N_w,) bool: False for frames whose masks are withheld (never painted, never
    propagated to, never a target); frame_indices the frames' numbers; model, objective: the model
    being tuned and the objective (renderer, texel visibility); reconstruct: images (B, 3, S, S) ->
    :class:`Reconstruction` with the video's camera offset applied (call under ``torch.no_grad()``
    for what is fixed over the window).
    """

    window: Window
    images: torch.Tensor
    masks: torch.Tensor
    targets: torch.Tensor
    frame_indices: list[int]
    model: CategoryModel
    objective: Objective
    reconstruct: Callable[[torch.Tensor], Reconstruction]


@runtime_checkable
class PartLoss(Protocol):
    """A window-level loss (the part-correspondence loss of ``vmr.adapt.parts``).

    ``begin_window(context)`` prepares the window (e.g. stripes, propagated part maps, the UV part
    map); ``loss(rec, positions)`` is the unweighted scalar for a batch: rec the batch's
    :class:`Reconstruction`, positions (B,) int64 the batch frames' positions within the window
    (indices into ``context.images``; never a withheld frame).
    """

    def begin_window(self, context: WindowContext) -> None: ...

    def loss(self, rec: Reconstruction, positions: torch.Tensor) -> torch.Tensor: ...


# ------------------------------------------------------------------------------ predictions


#: :meth:`FramePredictions.blend` averages two camera rotations at most this far apart (degrees).
BLEND_MAX_DEGREES = 60.0


@dataclass
class FramePredictions:
    """Per-frame predictions of N frames (CPU float32): verts (N, V, 3), cam (N, 7) (offset applied
    where there is one), beta (N, N_b), flow (N, 2, H_uv, W_uv); done (N,) bool, which frames are set;
    weight (N,) the total weight blended into each frame so far (:meth:`blend`)."""

    verts: torch.Tensor
    cam: torch.Tensor
    beta: torch.Tensor
    flow: torch.Tensor
    done: torch.Tensor
    weight: torch.Tensor

    FIELDS = ("verts", "cam", "beta", "flow", "done", "weight")

    @staticmethod
    def empty(n: int, model: CategoryModel) -> FramePredictions:
        cfg = model.config
        h, w = cfg.uv_size
        v, nb = model.template_vertices.shape[0], cfg.num_bases
        return FramePredictions(torch.zeros(n, v, 3), torch.zeros(n, 7), torch.zeros(n, nb), torch.zeros(n, 2, h, w),
                                torch.zeros(n, dtype=torch.bool), torch.zeros(n))  # fmt: skip

    def set(self, positions: torch.Tensor, rec: Reconstruction) -> None:
        """Frames ``positions`` (B,) become ``rec``'s predictions (weight 1), whatever they were."""
        self.verts[positions] = rec.verts.detach().float().cpu()
        self.cam[positions] = rec.prediction.cam.detach().float().cpu()
        self.beta[positions] = rec.prediction.beta.detach().float().cpu()
        self.flow[positions] = rec.prediction.flow.detach().float().cpu()
        self.done[positions] = True
        self.weight[positions] = 1.0

    def blend(self, positions: torch.Tensor, rec: Reconstruction, weights: torch.Tensor) -> None:
        """Blend ``rec``'s predictions of frames ``positions`` (B,) in with ``weights`` (B,) > 0.

        Concretely, with W the frame's weight so far and w its new weight, x -> (W x + w x_new) / (W + w)
        for verts, beta, flow and the camera's scale and translation; the quaternion q -> the
        normalised W q + w s q_new, s = +-1 the sign that puts q_new on q's side (q and -q are one
        rotation), where the two rotations are at most :data:`BLEND_MAX_DEGREES` apart; further apart
        (the windows disagree, e.g. one sees the animal from behind) there is no meaningful mean and
        q becomes q_new if w > W, else stays. Then W -> W + w. A frame blended once is exactly its
        prediction, so blending every window's predictions is the running weighted mean over the windows.
        """
        w = torch.as_tensor(weights, dtype=torch.float32).cpu()
        if w.shape != positions.shape or not bool((w > 0).all()):
            raise ValueError(f"weights: expected {tuple(positions.shape)} positive numbers, got {tuple(w.shape)}")
        old = self.weight[positions]
        a, b = (old / (old + w)), (w / (old + w))

        def mix(field: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
            shape = (-1,) + (1,) * (new.dim() - 1)
            return a.view(shape) * field[positions] + b.view(shape) * new

        cam = rec.prediction.cam.detach().float().cpu()
        q_old, q_new = self.cam[positions, 3:], cam[:, 3:]
        dot = (q_old * q_new).sum(-1, keepdim=True)
        sign = torch.where(dot < 0, -1.0, 1.0)
        q = a.view(-1, 1) * q_old + b.view(-1, 1) * sign * q_new
        apart = torch.rad2deg(2 * torch.arccos(dot.abs().clamp(max=1.0))) > BLEND_MAX_DEGREES
        far = (old > 0).view(-1, 1) & apart
        q = torch.where(far, torch.where((w > old).view(-1, 1), q_new, q_old), q)
        self.verts[positions] = mix(self.verts, rec.verts.detach().float().cpu())
        self.beta[positions] = mix(self.beta, rec.prediction.beta.detach().float().cpu())
        self.flow[positions] = mix(self.flow, rec.prediction.flow.detach().float().cpu())
        self.cam[positions] = torch.cat((mix(self.cam[:, :3], cam[:, :3]), q / q.norm(dim=-1, keepdim=True)), 1)
        self.done[positions] = True
        self.weight[positions] = old + w

    def camera(self, z_offset: float, positions=None) -> WeakPerspectiveCamera:
        cam = self.cam if positions is None else self.cam[positions]
        return WeakPerspectiveCamera.from_vector(cam, z_offset=z_offset)

    def state(self) -> dict:
        return {k: getattr(self, k).clone() for k in self.FIELDS}

    @staticmethod
    def from_state(d: dict) -> FramePredictions:
        d = dict(d)
        d.setdefault("weight", d["done"].float())  # checkpoints written before blending existed
        return FramePredictions(**{k: d[k] for k in FramePredictions.FIELDS})


@torch.no_grad()
def predict_frames(model: CategoryModel, images: torch.Tensor, positions, offset, device,
                   out: FramePredictions, weights=None) -> None:  # fmt: skip
    """Predict frames ``positions`` of ``images`` (N, 3, S, S) in eval mode into ``out`` (with ``offset``):
    :meth:`FramePredictions.set`, or :meth:`FramePredictions.blend` with ``weights`` (one per position)."""
    was = model.training
    model.eval()
    positions = torch.as_tensor(list(positions), dtype=torch.long)
    weights = None if weights is None else torch.as_tensor(list(weights), dtype=torch.float32)
    for s in range(0, len(positions), PREDICTION_CHUNK):
        chunk = positions[s:s + PREDICTION_CHUNK]
        rec = with_camera_offset(model(images[chunk].to(device)), offset)
        if weights is None:
            out.set(chunk, rec)
        else:
            out.blend(chunk, rec, weights[s:s + PREDICTION_CHUNK])
    model.train(was)


@torch.no_grad()
def score_hypotheses(model: CategoryModel, objective: Objective, images: torch.Tensor, masks: torch.Tensor,
                     n: int, device) -> list[float]:  # fmt: skip
    """Mean hard IoU of the silhouettes with the masks for each of ``n`` azimuth offsets 360 k / n.

    images (B, 3, S, S), masks (B, S, S) (CPU or device). Returns n floats (k = 0 first).
    """
    from vmr.eval.iou import mask_iou

    was = model.training
    model.eval()
    scores = [0.0] * n
    for s in range(0, images.shape[0], PREDICTION_CHUNK):
        img = images[s:s + PREDICTION_CHUNK].to(device)
        msk = masks[s:s + PREDICTION_CHUNK].to(device)
        rec = model(img)
        for k in range(n):
            off = azimuth_quaternion(360.0 * k / n, rec.verts.dtype, rec.verts.device)
            sil = objective.silhouette(with_camera_offset(rec, off), model.faces)
            scores[k] += float(mask_iou(sil, msk > 0.5).sum())
    model.train(was)
    return [v / images.shape[0] for v in scores]


# ------------------------------------------------------------------------------ result


@dataclass
class AdaptResult:
    """What :func:`adapt` returns (and what the output writers read).

    config: the resolved :class:`AdaptConfig`; frames: the :class:`VideoFrames`; windows; reporting
    (N,) window index per frame; withheld (N,) bool; azimuth: the kept offset in degrees;
    hypothesis_scores: mean IoU per azimuth (k = 0 first); before / after: :class:`FramePredictions`;
    log: one dict per window (mean weighted terms, seconds, iterations run of planned_iterations,
    budget_stop); budget: {"time_budget_s", "hit", "first_cut_window", "iterations",
    "planned_iterations"} of this call (:func:`adapt`'s ``time_budget``); renderer: the backend that ran;
    z_offset: the cameras' depth offset; part_loss: which part loss ran (or why none did);
    metrics / files: filled by the output writers; out: the output folder.
    """

    config: AdaptConfig
    frames: VideoFrames
    windows: list[Window]
    reporting: list[int]
    withheld: torch.Tensor
    azimuth: float
    hypothesis_scores: list[float]
    before: FramePredictions
    after: FramePredictions
    log: list[dict]
    renderer: str
    z_offset: float
    out: Path
    part_loss: str = "off"
    seconds: float = 0.0
    budget: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)


class AdaptInterrupted(Interrupted):
    """Ctrl-C during adaptation; the checkpoint of the last finished window (if any) stands."""


# ------------------------------------------------------------------------------ the loop


def objective_weights(config: AdaptConfig) -> LossWeights:
    """The :class:`LossWeights` of the objective's terms that adaptation uses (the others 0)."""
    w = config.weights
    return LossWeights(mask=w.mask, texture=w.texture, laplacian=w.laplacian, arap=w.arap, keypoint=0.0,
                       flow_dt=0.0, camera=0.0, deform=0.0)  # fmt: skip


def lr_factor(config: AdaptConfig, window: int, iteration: int) -> float:
    """The learning-rate factor of iteration ``iteration`` of window ``window``: 1 without warm-up;
    with W = ``config.warmup_iterations`` > 0, min(1, (n + 1) / W), n the iteration's number in the
    run (window x N_t + iteration; counted in each window alone when Adam's state does not carry).

    Why it exists (an option, off by default): Adam's first steps from a fresh state move every
    parameter by about lr whatever its gradient (bias-corrected m / sqrt(v) = sign(g)); at the
    paper's lr 1e-4 on the 14 M parameters of the shipped bird model that turned the predicted
    cameras of a whole window by about 150 degrees about the vertical within 10 iterations (the mesh
    seen from behind), with the camera head frozen too, i.e. through the encoder's features. A
    40-iteration warm-up at 1e-4 only delayed it on the demo video (later windows turned; PCK 0.338
    -> 0.321), so the measured remedy is the lower default lr (:data:`vmr.adapt.config.LEARNING_RATE`).
    """
    w = config.warmup_iterations
    if w == 0:
        return 1.0
    n = iteration + (window * config.iterations if config.carry_adam_state else 0)
    return min(1.0, (n + 1) / w)


class _Run:
    """State of one adaptation: the model, its optimiser, the objective, the offset, the predictions."""

    def __init__(self, model: CategoryModel, frames: VideoFrames, config: AdaptConfig, part_loss):
        self.cfg = config
        self.device = torch.device(config.device)
        self.model = model.to(self.device)
        self.model.net.set_stage(StageFlags())  # every part tuned, dV on
        self.frames = frames
        self.objective = Objective(dataclasses.replace(config.objective, renderer=config.renderer), model,
                                   frames.size, self.device)  # fmt: skip
        if config.objective.sigma is None:  # the default sigma at the sharpness the model was trained at
            self.objective = self.objective.sharpened(trained_sigma_factor(model))
        self.lw = objective_weights(config)
        self.part_loss = part_loss if config.weights.part > 0 else None
        self.offset: torch.Tensor | None = None
        self.untuned_beta: torch.Tensor | None = None  # (N, N_b), set by adapt() from the untuned predictions
        self.windows = sliding_windows(len(frames), config.window_size, config.stride)
        self.reporting = reporting_windows(self.windows, len(frames))
        self.fade = fade_weights(self.windows, len(frames))
        self.withheld = torch.tensor([config.is_withheld(f) for f in frames.frame_indices], dtype=torch.bool)
        self.optimizer = self.new_optimizer()

    def new_optimizer(self):
        """Adam over every trainable parameter at ``lr``; the camera head's at ``lr * camera_lr_scale``
        and the deformation head's at ``lr * deform_lr_scale`` (a head is left out when its scale is 0)."""
        net = self.model.net
        heads = ((net.camera, self.cfg.camera_lr_scale), (net.deform, self.cfg.deform_lr_scale))
        in_head = {id(p) for module, _ in heads for p in module.parameters()}
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        groups = [{"params": [p for p in trainable if id(p) not in in_head], "lr": self.cfg.lr}]
        groups += [{"params": [p for p in module.parameters() if p.requires_grad], "lr": self.cfg.lr * scale}
                   for module, scale in heads if scale > 0]  # fmt: skip
        groups = [g for g in groups if g["params"]]
        self.base_lrs = [g["lr"] for g in groups]
        return torch.optim.Adam(groups, lr=self.cfg.lr)

    def reconstruct(self, images: torch.Tensor) -> Reconstruction:
        return with_camera_offset(self.model(images), self.offset)

    def trainable(self, window: Window) -> torch.Tensor:
        """(n,) positions of the window's frames whose masks may be targets."""
        pos = torch.arange(window.start, window.stop)
        return pos[~self.withheld[window.start:window.stop]]

    def begin_window(self, window: Window) -> None:
        if self.part_loss is None:
            return
        sl = slice(window.start, window.stop)
        ctx = WindowContext(window, self.frames.images[sl].to(self.device), self.frames.masks[sl].to(self.device),
                            ~self.withheld[sl], self.frames.frame_indices[sl], self.model, self.objective,
                            self.reconstruct)  # fmt: skip
        self.part_loss.begin_window(ctx)

    def batch_of(self, window: Window, iteration: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B,) frame positions and the (B,) derangement (None for a batch of one) of an iteration,
        drawn by a generator seeded by (seed, window, iteration) only."""
        g = torch.Generator().manual_seed(_seed(self.cfg.seed, 1, window.index, iteration))
        pool = self.trainable(window)
        pick = pool[torch.randperm(len(pool), generator=g)[: self.cfg.batch_size]]
        perm = derangement(len(pick), g) if len(pick) >= 2 else None
        return pick, perm

    def losses(self, window: Window, pick: torch.Tensor, perm: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """Unweighted loss terms of one batch, by :class:`AdaptWeights` names (active ones only; the swap
        losses need a pair, so a batch of one frame, e.g. a window with one trainable frame, has none)."""
        w = self.cfg.weights
        images = self.frames.images[pick].to(self.device)
        masks = self.frames.masks[pick].to(self.device)
        rec = self.reconstruct(images)
        terms, _ = self.objective.terms(self.model, rec, {"image": images, "mask": masks}, self.lw)
        faces, renderer = self.model.faces, self.objective.renderer
        if perm is not None and w.texture_invariance > 0:
            terms["texture_invariance"] = texture_invariance_loss(
                renderer, self.objective.perceptual, rec.verts, faces, rec.camera, rec.texture(images), images, masks,
                perm.to(self.device))  # fmt: skip
        if perm is not None and w.base_invariance > 0:
            terms["base_invariance"] = base_invariance_loss(renderer, rec.base, rec.prediction.dV, faces, rec.camera,
                                                            masks, perm.to(self.device),
                                                            self.cfg.detach_base_invariance)  # fmt: skip
        if self.part_loss is not None:
            terms["part"] = self.part_loss.loss(rec, (pick - window.start).to(self.device))
        if w.coefficient_anchor > 0:
            terms["coefficient_anchor"] = coefficient_anchor_loss(rec.prediction.beta, self.untuned_beta[pick])
        return terms

    def step(self, window: Window, iteration: int) -> dict[str, float]:
        pick, perm = self.batch_of(window, iteration)
        terms = self.losses(window, pick, perm)
        active = self.cfg.weights.active()
        total, logged = None, {}
        for name, term in terms.items():
            weighted = active[name] * term.reshape(())
            total = weighted if total is None else total + weighted
            logged[name] = float(weighted.detach())
        logged["total"] = float(total.detach())
        if not math.isfinite(logged["total"]):
            raise FloatingPointError(f"window {window.index} iteration {iteration}: loss is {logged}")
        factor = lr_factor(self.cfg, window.index, iteration)
        for group, base in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = base * factor
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        return logged

    # -------------------------------------------------------------- checkpoints

    def save(self, path: Path, next_window: int, before, after, log, scores) -> None:
        atomic_torch_save({
            "version": 1, "kind": "vmr-adapt", "config": self.cfg.to_dict(), "names": list(self.frames.names),
            "next_window": int(next_window), "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(), "offset": self.offset, "hypothesis_scores": list(scores),
            "before": before.state(), "after": after.state(), "log": list(log),
        }, path)  # fmt: skip


def _load_resume(path: Path, run: _Run) -> dict | None:
    if not path.exists():
        return None
    state = load_checkpoint(path, map_location="cpu", hint=RESUME_HINT)
    if state.get("kind") != "vmr-adapt":
        raise CheckpointError(f"{path}: not an adaptation checkpoint")
    stored = AdaptConfig.from_dict(state["config"]).to_dict()
    check_config(stored, run.cfg.to_dict(), RESUMABLE_CHANGES, source=str(path))
    if list(state["names"]) != list(run.frames.names):
        raise CheckpointError(f"{path} was written for another video ({len(state['names'])} frames, first "
                              f"{state['names'][:1]}; now {len(run.frames)} frames, first {run.frames.names[:1]}); "
                              "use another output folder or start without resuming")  # fmt: skip
    return state


def adapt(model: CategoryModel, video_items, config: AdaptConfig | None = None, out=None, resume: bool = False,
          progress: bool = True, part_loss: PartLoss | str | None = "auto", names: Sequence[str] | None = None,
          callback: Callable[[int, int, dict], None] | None = None, write: bool = True,
          gt_masks=None, time_budget: float | None = None,
          clock: Callable[[], float] = time.monotonic) -> AdaptResult:  # fmt: skip
    """Adapt ``model`` (tuned in place) to one video; returns the :class:`AdaptResult`.

    Args:
        model: a trained :class:`CategoryModel`.
        video_items: the video's frames as :class:`vmr.data.types.DatasetItem` s (a ``RealVideo``,
            a ``RenderedVideo`` made with ``ground_truth=False``, or a list of items), all cropped
            to one size S (the model's input size).
        config: :class:`AdaptConfig` (default: the paper's settings).
        out: the output folder (checkpoint and, with ``write``, the outputs of
            :func:`vmr.adapt.outputs.write_outputs`).
        resume: continue from ``out``'s checkpoint (without one, start afresh).
        progress: a progress bar per window with the weighted loss terms.
        part_loss: a :class:`PartLoss`; "auto": :func:`vmr.adapt.partloss.make_part_loss` (optical-flow
            stripes) when ``vmr.adapt.parts`` is importable; None, or ``config.weights.part == 0``:
            no part loss. ``AdaptResult.part_loss`` says which ran.
        names: the frames' output file stems (default: the items' ``id``).
        callback: ``callback(window, iteration, logged)`` after every iteration (hooks, tests).
        write: write the outputs at the end.
        gt_masks: None or the N full-frame (H, W) bool masks J and F are scored on
            (:func:`vmr.adapt.outputs.video_metrics`; default: the crops' masks).
        time_budget: None, or seconds (>= 0) this call may spend before the outputs: checked before
            every iteration; once spent, the current window ends early and later windows run no
            iteration (module docstring, "Time budget"; ``AdaptResult.budget`` says what was cut).
        clock: seconds of a monotonic clock (the budget's; a test may pass its own).

    Raises AdaptInterrupted on Ctrl-C (after the last finished window's checkpoint).
    """
    if not isinstance(model, CategoryModel):
        raise TypeError(f"model: expected a vmr.model CategoryModel, got {type(model).__name__}")
    config = (config or AdaptConfig()).resolved()
    if out is None:
        raise ValueError("out: the output folder is required")
    if time_budget is not None and (isinstance(time_budget, bool) or not isinstance(time_budget, (int, float))
                                    or not math.isfinite(time_budget) or time_budget < 0):  # fmt: skip
        raise ValueError(f"time_budget={time_budget!r}: expected None or a number of seconds >= 0")
    deadline = None if time_budget is None else clock() + float(time_budget)
    part_loss, part_note = _part_loss(part_loss, model, config)
    if part_loss is not None and not isinstance(part_loss, PartLoss):
        raise TypeError(f"part_loss: expected an object with begin_window(context) and loss(rec, positions), got "
                        f"{type(part_loss).__name__}")  # fmt: skip
    t0 = time.time()
    frames = VideoFrames.from_items(video_items, names)
    out = Path(out)
    run = _Run(model, frames, config, part_loss)
    ckpt = out / CHECKPOINT
    state = _load_resume(ckpt, run) if resume else None
    n = len(frames)
    if state is None:
        before = FramePredictions.empty(n, model)
        predict_frames(model, frames.images, range(n), None, run.device, before)
        after, log, scores, first = FramePredictions.empty(n, model), [], [], 0
    else:
        model.load_state_dict(state["model"])
        run.offset = None if state["offset"] is None else state["offset"].to(run.device)
        run.optimizer.load_state_dict(state["optimizer"])
        before, after = FramePredictions.from_state(state["before"]), FramePredictions.from_state(state["after"])
        log, scores, first = list(state["log"]), list(state["hypothesis_scores"]), int(state["next_window"])
        if progress and first < len(run.windows):
            print(f"resuming {ckpt}: {first} of {len(run.windows)} windows done")
    run.untuned_beta = temporal_mean(before.beta, config.anchor_radius)  # (N, N_b), the anchor's targets
    out.mkdir(parents=True, exist_ok=True)
    if progress and first == 0:
        print(f"adapting to {n} frames at {frames.size} px: {len(run.windows)} windows of {config.window_size} "
              f"(stride {config.stride}), {config.iterations} iterations each, batch {config.batch_size}, "
              f"renderer {run.objective.renderer_name}, device {run.device}; withheld masks: "
              f"{int(run.withheld.sum())} frames")  # fmt: skip
    guard_cm = interrupt_guard()
    guard = guard_cm.__enter__()
    spent = (lambda: False) if deadline is None else (lambda: clock() >= deadline)
    budget = {"time_budget_s": time_budget, "hit": False, "first_cut_window": None, "iterations": 0,
              "planned_iterations": 0}  # fmt: skip
    try:
        for window in run.windows[first:]:
            tw = time.time()
            if window.index == 0:
                scores = _choose_offset(run, window)
                if progress:
                    print("camera hypotheses (azimuth: mean IoU on window 0): " + ", ".join(
                        f"{360 * k / len(scores):.0f}: {s:.3f}" for k, s in enumerate(scores)))  # fmt: skip
            elif not config.carry_adam_state:
                run.optimizer = run.new_optimizer()
            model.train()
            sums: dict[str, float] = {}
            trainable = len(run.trainable(window))
            planned = config.iterations if trainable else 0  # a window of withheld frames only: nothing to fit
            if planned and not spent():
                run.begin_window(window)  # the part maps (optical flow): only for a window that will iterate
            bar = tqdm(total=planned, desc=f"window {window.index + 1}/{len(run.windows)} "
                       f"[{window.start}, {window.stop})", disable=not progress, dynamic_ncols=True)  # fmt: skip
            iterations = 0  # run so far; == planned unless the budget was spent
            try:
                for it in range(planned):
                    guard.check()  # a Ctrl-C is honoured here, between whole iterations
                    if spent():
                        break
                    logged = run.step(window, it)
                    iterations += 1
                    for k, v in logged.items():
                        sums[k] = sums.get(k, 0.0) + v
                    bar.update(1)
                    bar.set_postfix({k: f"{v:.3g}" for k, v in logged.items()}, refresh=False)
                    if callback is not None:
                        callback(window.index, it, logged)
            finally:
                bar.close()
            cut = iterations < planned
            if cut and not budget["hit"]:
                budget.update(hit=True, first_cut_window=window.index)
                if progress:
                    print(f"time budget of {time_budget:.0f} s spent: window {window.index + 1} ran {iterations} of "
                          f"{planned} iterations; later windows only predict their frames")  # fmt: skip
            budget["iterations"] += iterations
            budget["planned_iterations"] += planned
            if config.blend_windows:
                fade = run.fade[window.index]
                predict_frames(model, frames.images, list(fade), run.offset, run.device, after,
                               list(fade.values()))  # fmt: skip
            else:
                mine = [p for p in window.positions if run.reporting[p] == window.index]
                predict_frames(model, frames.images, mine, run.offset, run.device, after)
            log.append({"window": window.index, "start": window.start, "stop": window.stop,
                        "iterations": iterations, "planned_iterations": planned, "budget_stop": cut,
                        "seconds": time.time() - tw, **{k: v / max(iterations, 1) for k, v in sums.items()}})  # fmt: skip
            run.save(ckpt, window.index + 1, before, after, log, scores)
    except KeyboardInterrupt:
        if guard.forced:
            raise
        done = ckpt if ckpt.exists() else None
        where = f"the checkpoint {done} holds the finished windows" if done else "no window had finished"
        raise AdaptInterrupted(f"adaptation interrupted; {where}; continue with --resume", done,
                              signum=guard.signal) from None  # fmt: skip
    finally:
        guard_cm.__exit__(None, None, None)
    model.eval()
    azimuth = 0.0 if not scores else 360.0 * int(np.argmax(scores)) / len(scores)
    result = AdaptResult(config, frames, run.windows, run.reporting, run.withheld, azimuth, scores, before, after,
                         log, run.objective.renderer_name, float(model.z_offset), out, part_note,
                         seconds=time.time() - t0, budget=budget)  # fmt: skip
    if write:
        from .outputs import write_outputs

        write_outputs(result, model, gt_masks, progress=progress)
    return result


def _part_loss(part_loss, model: CategoryModel, config: AdaptConfig) -> tuple[PartLoss | None, str]:
    """The part loss to use and a note saying which (or why none)."""
    if config.weights.part == 0:
        return None, "off (weight 0)"
    if part_loss is None:
        return None, "off (none given)"
    if isinstance(part_loss, str):
        if part_loss != "auto":
            raise ValueError(f"part_loss={part_loss!r}: expected 'auto', None or a PartLoss")
        try:
            from .partloss import make_part_loss

            return make_part_loss(model), "stripes propagated by DIS optical flow (vmr.adapt.parts)"
        except ImportError as exc:
            return None, f"off (vmr.adapt.parts unavailable: {exc})"
    return part_loss, type(part_loss).__name__


def _choose_offset(run: _Run, window: Window) -> list[float]:
    """Score the camera hypotheses on the window's trainable frames; keep the best as ``run.offset``."""
    n = run.cfg.camera_hypotheses
    pos = run.trainable(window)
    if n == 1 or len(pos) == 0:
        run.offset = None
        return []  # nothing to choose (one hypothesis) or nothing to score it on
    scores = score_hypotheses(run.model, run.objective, run.frames.images[pos], run.frames.masks[pos], n, run.device)
    best = int(np.argmax(scores))  # ties keep the smallest azimuth (0: the model's own camera)
    run.offset = None if best == 0 else azimuth_quaternion(360.0 * best / n, device=run.device)
    return scores
