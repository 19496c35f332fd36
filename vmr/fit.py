"""``vmr fit``: deform an icosphere and learn its vertex colours to match renders of a target.

The classic differentiable-rendering job: N cameras around the target, soft silhouettes and
colours rendered by the chosen backend (``renderers.MeshRenderer``), losses (silhouette, colour,
Laplacian, edge length), Adam. Writes the fitted mesh (OBJ with vertex colours, and its vertices
as .npy), an animation of the optimisation (GIF and MP4), a loss-curve PNG, a JSON summary with
the final silhouette IoU, and a checkpoint to resume from.

:func:`fit` composes the parts: :func:`setup` (the fixed problem), :class:`State` (what the
optimisation changes, saved in the checkpoint), :func:`train_step`, :func:`evaluate` and
:func:`write_outputs`. Resume: ``fit(..., resume=True)`` continues ``out/checkpoint.pt`` when its
settings equal the current ones except ``steps`` (a longer run extends it); without a checkpoint
it says so and starts at step 0. Ctrl-C saves the checkpoint at the last whole step and raises
:class:`FitInterrupted`.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

import renderers
from renderers import cameras as C
from renderers.auto import AUTO, resolve

from . import meshreg, shapes
from .checkpoint import (
    RESUME_HINT,
    atomic_torch_save,
    atomic_write_text,
    check_config,
    interrupt_guard,
    load_checkpoint,
)
from .errors import CheckpointError, Interrupted
from .eval import silhouette_iou
from .io import read_mesh, write_obj

CHECKPOINT = "checkpoint.pt"
RESUMABLE = ("steps",)  # settings a resumed run may change (a longer run extends the checkpoint's)
GREY = 0.7  # colour of a target mesh without colours
FRAME_MS = 100  # GIF frame delay and 1 / MP4 frame rate


@dataclass(frozen=True)
class FitConfig:
    """Settings of one fit. ``target`` None means the built-in default shape; ``renderer`` "auto"
    means the fastest backend available on ``device`` (``renderers.auto.fastest``)."""

    target: str | None = None
    renderer: str = AUTO
    views: int = 8
    steps: int = 200
    image_size: int = 64
    sigma: float = 1e-4
    gamma: float = 1e-4
    lr: float = 0.01
    colour_lr: float = 0.05
    w_silhouette: float = 1.0
    w_rgb: float = 1.0
    w_laplacian: float = 2.0
    w_edge: float = 0.5
    subdivisions: int = 3
    seed: int = 0
    device: str = "cpu"
    frames: int = 40
    save_every: int = 50
    eval_size: int = 128

    def __post_init__(self):
        for name in ("views", "steps", "image_size", "frames", "save_every", "eval_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"FitConfig.{name}={v!r}: expected a positive integer")
        if not 0 <= self.subdivisions <= 6:
            raise ValueError(f"FitConfig.subdivisions={self.subdivisions!r}: expected 0..6")
        if not isinstance(self.renderer, str):
            raise TypeError(f"FitConfig.renderer={self.renderer!r}: expected a backend name or 'auto'")


class FitInterrupted(Interrupted):
    """Ctrl-C during :func:`fit`: ``checkpoint`` holds the state after ``step`` of ``steps`` whole steps."""


def load_target(path: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target mesh normalised to the unit sphere: verts (V, 3) float32, faces (F, 3) int64,
    vertex colours (V, 3) float32 in [0, 1] (grey where the file has none)."""
    if path is None:
        v, f, c = shapes.default_target()
    else:
        mesh = read_mesh(path)
        v, f, c = mesh.verts, mesh.faces, mesh.colours
        if c is None:
            c = np.full((len(v), 3), GREY, np.float32)
    return shapes.normalize_to_unit_sphere(v), f, np.asarray(c, np.float32)


def make_cameras(n: int, image_size: int, device: str, distance: float = 3.2) -> C.PerspectiveCamera:
    """n cameras on an orbit around the origin, elevations alternating +30 / -15 degrees."""
    az = torch.arange(n, dtype=torch.float32) * (2 * math.pi / n)
    el = torch.where(torch.arange(n) % 2 == 0, torch.tensor(math.radians(30.0)), torch.tensor(math.radians(-15.0)))
    eye = distance * torch.stack((torch.cos(el) * torch.sin(az), torch.sin(el), torch.cos(el) * torch.cos(az)), -1)
    return C.PerspectiveCamera.look_at(eye.to(device), torch.zeros(n, 3, device=device), 45.0,
                                       (image_size, image_size))  # fmt: skip


def render(verts, faces, colours, cams, settings: renderers.RasterSettings, renderer: str) -> torch.Tensor:
    """verts (V, 3), faces (F, 3), colours (V, 3), cameras of batch N -> rgba (N, 4, H, W) (one mesh, every view)."""
    return renderers.MeshRenderer(settings, renderer=renderer)(verts[None], faces, colours[None], cams)


# ---------------------------------------------------------------------------------------------
# the parts


@dataclass(frozen=True)
class Problem:
    """What stays fixed during a fit: target mesh (Vt, 3) / (Ft, 3) / colours (Vt, 3), the sphere
    (V, 3) / (F, 3) and its edges (E, 2), N training cameras, the renderer and the target images
    (N, 4, H, W)."""

    target_verts: torch.Tensor
    target_faces: torch.Tensor
    target_colours: torch.Tensor
    sphere_verts: torch.Tensor
    sphere_faces: torch.Tensor
    edges: torch.Tensor
    cameras: C.PerspectiveCamera
    renderer: renderers.MeshRenderer
    target: torch.Tensor


def setup(cfg: FitConfig) -> Problem:
    """Load the target, build the sphere, cameras and renderer, render the targets (no gradient)."""
    dev = torch.device(cfg.device)
    tv, tf, tc = (torch.as_tensor(a, device=dev) for a in load_target(cfg.target))
    sv, sf = (torch.as_tensor(a, device=dev) for a in shapes.icosphere(cfg.subdivisions, radius=0.9))
    cams = make_cameras(cfg.views, cfg.image_size, cfg.device)
    settings = renderers.RasterSettings(image_size=cfg.image_size, sigma=cfg.sigma, gamma=cfg.gamma,
                                        texture_type="vertex")  # fmt: skip
    mr = renderers.MeshRenderer(settings, renderer=cfg.renderer)
    with torch.no_grad():
        target = mr(tv[None], tf, tc[None], cams)
    return Problem(tv, tf, tc, sv, sf, meshreg.edges(sf), cams, mr, target)


@dataclass
class State:
    """What the optimisation changes: vertex offsets (V, 3), colour logits (V, 3), Adam, the number
    of whole steps done, the per-step loss records and the animation frames (each (2H, k W, 3)
    uint8: target row over fit row, k views) with the step each shows."""

    offsets: torch.Tensor
    colour_logits: torch.Tensor
    optimizer: torch.optim.Optimizer
    step: int = 0
    history: list[dict] = field(default_factory=list)
    frames: list[torch.Tensor] = field(default_factory=list)
    frame_steps: list[int] = field(default_factory=list)

    @staticmethod
    def new(problem: Problem, cfg: FitConfig) -> State:
        offsets = torch.zeros_like(problem.sphere_verts, requires_grad=True)
        logits = torch.zeros_like(problem.sphere_verts, requires_grad=True)
        opt = torch.optim.Adam([{"params": [offsets], "lr": cfg.lr}, {"params": [logits], "lr": cfg.colour_lr}])
        return State(offsets, logits, opt)

    def verts(self, problem: Problem) -> torch.Tensor:
        return problem.sphere_verts + self.offsets

    def colours(self) -> torch.Tensor:
        return torch.sigmoid(self.colour_logits)

    def to_checkpoint(self, cfg: FitConfig) -> dict:
        return dict(config=asdict(cfg), step=self.step, offsets=self.offsets.detach(),
                    colour_logits=self.colour_logits.detach(), optimizer=self.optimizer.state_dict(),
                    history=self.history, frames=self.frames, frame_steps=self.frame_steps)  # fmt: skip

    def load_checkpoint(self, ck: dict) -> None:
        with torch.no_grad():
            self.offsets.copy_(ck["offsets"])
            self.colour_logits.copy_(ck["colour_logits"])
        self.optimizer.load_state_dict(ck["optimizer"])
        self.step, self.history = int(ck["step"]), list(ck["history"])
        self.frames, self.frame_steps = list(ck["frames"]), list(ck["frame_steps"])


def train_step(problem: Problem, state: State, cfg: FitConfig) -> tuple[dict, torch.Tensor]:
    """One Adam step on all views; returns the loss record and the rendered images (N, 4, H, W)."""
    verts = state.verts(problem)
    img = problem.renderer(verts[None], problem.sphere_faces, state.colours()[None], problem.cameras)
    l_sil = (img[:, 3] - problem.target[:, 3]).square().mean()
    l_rgb = (img[:, :3] - problem.target[:, :3]).abs().mean()
    l_lap = meshreg.laplacian_loss(verts[None], problem.edges)
    l_edge = meshreg.edge_length_loss(verts[None], problem.edges)
    loss = cfg.w_silhouette * l_sil + cfg.w_rgb * l_rgb + cfg.w_laplacian * l_lap + cfg.w_edge * l_edge
    state.optimizer.zero_grad()
    loss.backward()
    state.optimizer.step()
    rec = dict(step=state.step, loss=loss.item(), silhouette=l_sil.item(), rgb=l_rgb.item(),
               laplacian=l_lap.item(), edge=l_edge.item())  # fmt: skip
    return rec, img.detach()


def _tile(rgba: torch.Tensor, views: list[int]) -> torch.Tensor:
    """rgba (N, 4, H, W) -> (H, len(views) * W, 3) uint8 image of the chosen views side by side."""
    img = rgba[views, :3].clamp(0, 1).permute(2, 0, 3, 1).reshape(rgba.shape[2], -1, 3)
    return (img * 255).to(torch.uint8).cpu()


def evaluate(problem: Problem, state: State, cfg: FitConfig) -> dict:
    """Mean hard-silhouette IoU of fit and target at ``eval_size`` over the training views and
    over ``views + 5`` cameras at other azimuths."""
    verts = state.verts(problem).detach()
    out = {}
    for key, n in (("iou", cfg.views), ("iou_held_out_views", cfg.views + 5)):
        cams = make_cameras(n, cfg.eval_size, cfg.device)
        iou = silhouette_iou(verts, problem.sphere_faces, problem.target_verts, problem.target_faces, cams,
                             cfg.eval_size, renderer=cfg.renderer)  # fmt: skip
        out[key] = float(iou.mean())
    return out


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _resumable(path: Path, cfg: FitConfig, log: Callable[[str], None]) -> dict | None:
    """The checkpoint at ``path`` if it fits ``cfg`` (CheckpointError naming what does not); None,
    said on ``log``, when there is none."""
    if not path.exists():
        log(f"resume: no checkpoint at {path}; starting at step 0")
        return None
    ck = load_checkpoint(path, map_location=cfg.device, hint=RESUME_HINT)
    check_config(ck.get("config", {}), asdict(cfg), RESUMABLE, source=str(path))
    if int(ck["step"]) > cfg.steps:
        raise CheckpointError(f"{path} is at step {ck['step']}, beyond steps={cfg.steps}; ask for {ck['step']} "
                              "steps or more to resume it")  # fmt: skip
    return ck


def _train(problem: Problem, state: State, cfg: FitConfig, ckpt: Path, progress: bool,
           callback: Callable[[int, dict], None] | None) -> float:  # fmt: skip
    """Run steps ``state.step .. cfg.steps - 1``; returns the seconds they took."""
    from tqdm import tqdm

    views_shown = list(range(0, cfg.views, max(1, cfg.views // 3)))[:3]
    target_row = _tile(problem.target, views_shown)
    frame_every = max(1, cfg.steps // cfg.frames)
    t0 = time.perf_counter()
    bar = tqdm(total=cfg.steps, initial=state.step, desc=f"fit[{cfg.renderer}]", disable=not progress,
               dynamic_ncols=True)  # fmt: skip
    mid_step = False  # True while the state is between two whole steps
    with interrupt_guard() as guard:
        try:
            while state.step < cfg.steps:
                mid_step = True
                rec, img = train_step(problem, state, cfg)
                state.history.append(rec)
                if state.step % frame_every == 0 or state.step == cfg.steps - 1:
                    state.frames.append(torch.cat((target_row, _tile(img, views_shown)), 0))
                    state.frame_steps.append(state.step)
                state.step += 1  # the state is now that after `step` whole steps
                mid_step = False
                bar.update(1)
                bar.set_postfix(loss=f"{rec['loss']:.4f}", sil=f"{rec['silhouette']:.4f}", rgb=f"{rec['rgb']:.4f}")
                if state.step % cfg.save_every == 0 or state.step == cfg.steps:
                    atomic_torch_save(state.to_checkpoint(cfg), ckpt)
                if callback is not None:
                    callback(state.step, rec)
                guard.check()
        except KeyboardInterrupt:
            bar.close()
            if guard.forced or mid_step:  # (a second Ctrl-C) mid-update: keep the last whole checkpoint
                saved = ckpt if ckpt.exists() else None
                raise FitInterrupted(f"interrupted at step {state.step} of {cfg.steps}; "
                                     + (f"last checkpoint {saved}" if saved else "no checkpoint saved"),
                                     saved, state.step, cfg.steps, guard.signal) from None  # fmt: skip
            atomic_torch_save(state.to_checkpoint(cfg), ckpt)
            raise FitInterrupted(f"interrupted at step {state.step} of {cfg.steps}; checkpoint saved to {ckpt}",
                                 ckpt, state.step, cfg.steps, guard.signal) from None  # fmt: skip
    bar.close()
    return time.perf_counter() - t0


def fit(cfg: FitConfig, out: str | Path, resume: bool = False, progress: bool = True,
        callback: Callable[[int, dict], None] | None = None, log: Callable[[str], None] | None = None) -> dict:  # fmt: skip
    """Run the fit; returns the summary that is also written to ``out/summary.json``.

    Args:
        cfg: the settings; ``cfg.renderer`` "auto" is resolved first (the summary names the backend).
        out: output folder, created when the first file is written.
        resume: continue ``out/checkpoint.pt`` (see the module docstring).
        progress: show a progress bar (stderr).
        callback: called as ``callback(steps_done, loss_record)`` after every step.
        log: where one-line notices go (default: stderr).

    Raises:
        FitInterrupted: Ctrl-C (or ``KeyboardInterrupt`` from ``callback``); the checkpoint is saved.
        CheckpointError: ``resume`` with a checkpoint of other settings (each one named) or unreadable.
    """
    log = log or _stderr
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"output folder {str(out)!r} is a file")
    asked, cfg = cfg.renderer, replace(cfg, renderer=resolve(cfg.renderer, cfg.device))
    torch.manual_seed(cfg.seed)
    ckpt = out / CHECKPOINT
    ck = _resumable(ckpt, cfg, log) if resume else None  # checked before the (slower) setup
    problem = setup(cfg)
    state = State.new(problem, cfg)
    if ck is not None:
        state.load_checkpoint(ck)
        log(f"resuming {ckpt} at step {state.step} of {cfg.steps}")
    if asked == AUTO:  # announced once the inputs are known to be good
        log(f"renderer: {cfg.renderer} (auto: the fastest available on {cfg.device})")
    start = state.step
    elapsed = _train(problem, state, cfg, ckpt, progress, callback)
    summary = dict(config=asdict(cfg), **evaluate(problem, state, cfg),
                   final_loss=state.history[-1] if state.history else None, steps_run=cfg.steps - start,
                   seconds=elapsed, seconds_per_step=elapsed / max(1, cfg.steps - start),
                   mesh_radius=float(state.verts(problem).detach().norm(dim=-1).max()),
                   available_renderers=renderers.available())  # fmt: skip
    summary["files"] = write_outputs(out, problem, state, summary, log)
    return summary


# ---------------------------------------------------------------------------------------------
# outputs


def write_outputs(out: Path, problem: Problem, state: State, summary: dict, log: Callable[[str], None]) -> dict:
    """Write every output of a fit into ``out``; returns {role: file name} of exactly the files
    written (``summary.json``, which holds this dict, included; the checkpoint is written by the
    training loop)."""
    out.mkdir(parents=True, exist_ok=True)
    verts = state.verts(problem).detach().cpu().numpy()
    files = {}
    files["mesh"] = write_obj(out / "mesh.obj", verts, problem.sphere_faces.cpu().numpy(),
                              state.colours().detach().cpu().numpy()).name  # fmt: skip
    np.save(out / "vertices.npy", verts)
    files["vertices"] = "vertices.npy"
    frames = [_label_frame(f.numpy(), s, summary["config"]["steps"]) for f, s in zip(state.frames, state.frame_steps)]
    if frames:
        files["animation"] = _write_gif(out / "fit.gif", frames).name
        mp4 = _write_mp4(out / "fit.mp4", frames, log)
        if mp4 is not None:
            files["video"] = mp4.name
    files["loss_curve"] = _plot_losses(out / "loss.png", state.history).name
    if (out / CHECKPOINT).exists():
        files["checkpoint"] = CHECKPOINT
    files["summary"] = "summary.json"
    atomic_write_text(out / "summary.json", json.dumps({**summary, "files": files}, indent=2))
    return files


def _label_frame(frame: np.ndarray, step: int, steps: int) -> np.ndarray:
    """(2H, W, 3) frame (target row over fit row) -> (2H + 14, W + 48, 3) with the rows labelled
    "target" and "fit" in a left margin and "step s / S" below."""
    from PIL import Image, ImageDraw

    h2, w, _ = frame.shape
    margin, caption = 48, 14
    canvas = Image.new("RGB", (w + margin, h2 + caption), (255, 255, 255))
    canvas.paste(Image.fromarray(frame), (margin, 0))
    draw = ImageDraw.Draw(canvas)
    for row, label in enumerate(("target", "fit")):
        draw.text((3, row * h2 // 2 + h2 // 4 - 6), label, fill=(0, 0, 0))
    draw.text((margin + 2, h2 + 1), f"step {step + 1} / {steps}", fill=(0, 0, 0))
    return np.asarray(canvas)


def _write_gif(path: Path, frames: list[np.ndarray]) -> Path:
    """Looping GIF, ``FRAME_MS`` per frame (PIL's duration is in milliseconds)."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=FRAME_MS, loop=0)
    return path


def _write_mp4(path: Path, frames: list[np.ndarray], log: Callable[[str], None]) -> Path | None:
    """H.264 MP4 at 1000 / ``FRAME_MS`` fps (frames doubled in size, padded to even sides), or None
    with a notice when imageio has no ffmpeg."""
    import imageio.v2 as imageio

    big = [np.kron(f, np.ones((2, 2, 1), dtype=np.uint8)) for f in frames]  # even sides for H.264
    try:
        imageio.mimsave(path, big, fps=1000 / FRAME_MS, macro_block_size=1)
    except (ImportError, RuntimeError, OSError) as exc:  # no ffmpeg backend: the GIF has the same frames
        path.unlink(missing_ok=True)
        log(f"fit.mp4 not written ({type(exc).__name__}: {exc}); fit.gif has the same frames")
        return None
    return path


def _plot_losses(path: Path, history: list[dict]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    steps = [h["step"] for h in history]
    for key in ("loss", "silhouette", "rgb", "laplacian", "edge"):
        ax.plot(steps, [max(h[key], 1e-12) for h in history], label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title("vmr fit")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
