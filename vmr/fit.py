"""``vmr fit``: deform an icosphere and learn its vertex colours to match renders of a target.

The classic differentiable-rendering job: N cameras around the target, soft silhouettes and
colours rendered by the chosen backend, losses (silhouette, colour, Laplacian, edge length),
Adam. Writes the fitted mesh (OBJ with vertex colours), an animation of the optimisation (GIF and,
where ffmpeg is available, MP4), a loss-curve PNG, a JSON summary with the final silhouette IoU,
and a checkpoint to resume from.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

import renderers
from renderers import cameras as C

from . import meshreg, shapes


@dataclass(frozen=True)
class FitConfig:
    """Settings of one fit. ``target`` None means the built-in default shape."""

    target: str | None = None
    renderer: str = "torch"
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
            if int(getattr(self, name)) < 1:
                raise ValueError(f"FitConfig.{name}={getattr(self, name)!r}: expected a positive integer")
        if not 0 <= self.subdivisions <= 6:
            raise ValueError(f"FitConfig.subdivisions={self.subdivisions!r}: expected 0..6")


def load_target(path: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target mesh normalized to the unit sphere: verts (V, 3), faces (F, 3), vertex colours (V, 3)."""
    if path is None:
        v, f, c = shapes.default_target()
    else:
        import trimesh

        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"target mesh {str(p)!r} does not exist")
        mesh = trimesh.load(p, force="mesh", process=False)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"target {str(p)!r} holds no triangle mesh")
        v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int64)
        try:
            c = np.asarray(mesh.visual.to_color().vertex_colors, np.float32)[:, :3] / 255.0
        except Exception:  # meshes whose visuals trimesh cannot convert get a neutral grey
            c = np.full((len(v), 3), 0.7, np.float32)
        if c.shape != (len(v), 3):
            c = np.full((len(v), 3), 0.7, np.float32)
    centre = (v.max(0) + v.min(0)) / 2
    v = v - centre
    v = v / np.linalg.norm(v, axis=1).max()
    return v.astype(np.float32), f, c.astype(np.float32)


def make_cameras(n: int, image_size: int, device: str, distance: float = 3.2) -> C.PerspectiveCamera:
    """n cameras on an orbit around the origin, elevations alternating +30 / -15 degrees."""
    az = torch.arange(n, dtype=torch.float32) * (2 * math.pi / n)
    el = torch.where(torch.arange(n) % 2 == 0, torch.tensor(math.radians(30.0)), torch.tensor(math.radians(-15.0)))
    eye = distance * torch.stack((torch.cos(el) * torch.sin(az), torch.sin(el), torch.cos(el) * torch.cos(az)), -1)
    return C.PerspectiveCamera.look_at(eye.to(device), torch.zeros(n, 3, device=device), 45.0,
                                       (image_size, image_size))  # fmt: skip


def render(verts, faces, colours, cams, settings, renderer):
    """verts (V, 3), faces (F, 3), colours (V, 3), cams with batch N -> rgba (N, 4, H, W)."""
    n = cams.K.shape[0]
    p = cams.transform(verts.unsqueeze(0).expand(n, -1, -1))
    fv = renderers.face_vertices(p, faces)
    tex = renderers.face_vertices(colours.unsqueeze(0).expand(n, -1, -1), faces)
    return renderers.rasterize(fv, tex, settings, renderer=renderer)


def silhouette_iou(verts_a, faces_a, verts_b, faces_b, cams, size: int) -> float:
    """Mean IoU of hard z-buffer silhouettes (pixel centres) of two meshes over the cameras."""
    s = renderers.RasterSettings(image_size=size, double_sided=True)
    masks = []
    for v, f in ((verts_a, faces_a), (verts_b, faces_b)):
        n = cams.K.shape[0]
        fv = renderers.face_vertices(cams.transform(v.unsqueeze(0).expand(n, -1, -1)), f)
        masks.append(renderers.zbuffer(fv.detach(), s)[1] >= 0)
    inter = (masks[0] & masks[1]).flatten(1).sum(1).double()
    union = (masks[0] | masks[1]).flatten(1).sum(1).double().clamp(min=1)
    return float((inter / union).mean())


def write_obj(path: Path, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray) -> None:
    """OBJ with per-vertex colours (``v x y z r g b``), read by trimesh, MeshLab and Blender."""
    with open(path, "w") as fh:
        fh.write("# written by vmr fit\n")
        for (x, y, z), (r, g, b) in zip(verts, colours.clip(0, 1)):
            fh.write(f"v {x:.6f} {y:.6f} {z:.6f} {r:.4f} {g:.4f} {b:.4f}\n")
        for a, b, c in faces + 1:
            fh.write(f"f {a} {b} {c}\n")


def _tile(rgba: torch.Tensor, views: list[int]) -> np.ndarray:
    """rgba (N, 4, H, W) -> (H, len(views) * W, 3) uint8 image of the chosen views."""
    img = rgba[views, :3].detach().clamp(0, 1).permute(2, 0, 3, 1).reshape(rgba.shape[2], -1, 3)
    return (img.cpu().numpy() * 255).astype(np.uint8)


def fit(cfg: FitConfig, out: str | Path, resume: bool = False, progress: bool = True) -> dict:
    """Run the fit; returns the summary that is also written to ``out/summary.json``."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    renderers.get(cfg.renderer, device=cfg.device)  # fail early, with the list of available backends
    torch.manual_seed(cfg.seed)
    dev = torch.device(cfg.device)
    tv, tf, tc = (torch.as_tensor(a, device=dev) for a in load_target(cfg.target))
    sv, sf = (torch.as_tensor(a, device=dev) for a in shapes.icosphere(cfg.subdivisions, radius=0.9))
    edge_index = meshreg.edges(sf)
    cams = make_cameras(cfg.views, cfg.image_size, cfg.device)
    settings = renderers.RasterSettings(image_size=cfg.image_size, sigma=cfg.sigma, gamma=cfg.gamma,
                                        texture_type="vertex")  # fmt: skip
    with torch.no_grad():
        target = render(tv, tf, tc, cams, settings, cfg.renderer)

    offsets = torch.zeros_like(sv, requires_grad=True)
    colour_logits = torch.zeros_like(sv, requires_grad=True)
    opt = torch.optim.Adam([{"params": [offsets], "lr": cfg.lr}, {"params": [colour_logits], "lr": cfg.colour_lr}])
    history: list[dict] = []
    frames: list[np.ndarray] = []
    start = 0
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=dev, weights_only=False)
        if ck["config"] != asdict(cfg):
            raise ValueError(f"{ckpt_path} was written by a different configuration; remove it or drop --resume")
        with torch.no_grad():
            offsets.copy_(ck["offsets"])
            colour_logits.copy_(ck["colour_logits"])
        opt.load_state_dict(ck["optimizer"])
        history, frames, start = ck["history"], ck["frames"], ck["step"]

    views_shown = list(range(0, cfg.views, max(1, cfg.views // 3)))[:3]
    frame_every = max(1, cfg.steps // cfg.frames)
    t0 = time.perf_counter()
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc=f"fit[{cfg.renderer}]",
               disable=not progress, dynamic_ncols=True)  # fmt: skip
    for step in bar:
        verts = sv + offsets
        colours = torch.sigmoid(colour_logits)
        img = render(verts, sf, colours, cams, settings, cfg.renderer)
        l_sil = (img[:, 3] - target[:, 3]).square().mean()
        l_rgb = (img[:, :3] - target[:, :3]).abs().mean()
        l_lap = meshreg.laplacian_loss(verts[None], edge_index)
        l_edge = meshreg.edge_length_loss(verts[None], edge_index)
        loss = cfg.w_silhouette * l_sil + cfg.w_rgb * l_rgb + cfg.w_laplacian * l_lap + cfg.w_edge * l_edge
        opt.zero_grad()
        loss.backward()
        opt.step()
        rec = dict(step=step, loss=loss.item(), silhouette=l_sil.item(), rgb=l_rgb.item(),
                   laplacian=l_lap.item(), edge=l_edge.item())  # fmt: skip
        history.append(rec)
        bar.set_postfix(loss=f"{rec['loss']:.4f}", sil=f"{rec['silhouette']:.4f}", rgb=f"{rec['rgb']:.4f}")
        if step % frame_every == 0 or step == cfg.steps - 1:
            frames.append(np.concatenate((_tile(target, views_shown), _tile(img, views_shown)), 0))
        if (step + 1) % cfg.save_every == 0 or step == cfg.steps - 1:
            torch.save(dict(config=asdict(cfg), step=step + 1, offsets=offsets.detach(),
                            colour_logits=colour_logits.detach(), optimizer=opt.state_dict(), history=history,
                            frames=frames), ckpt_path)  # fmt: skip
    elapsed = time.perf_counter() - t0

    with torch.no_grad():
        verts = (sv + offsets).detach()
        colours = torch.sigmoid(colour_logits).detach()
        eval_cams = make_cameras(cfg.views, cfg.eval_size, cfg.device)
        held_out = make_cameras(cfg.views + 5, cfg.eval_size, cfg.device)  # other azimuths than training
        iou = silhouette_iou(verts, sf, tv, tf, eval_cams, cfg.eval_size)
        iou_held = silhouette_iou(verts, sf, tv, tf, held_out, cfg.eval_size)
    write_obj(out / "mesh.obj", verts.cpu().numpy(), sf.cpu().numpy(), colours.cpu().numpy())
    np.save(out / "vertices.npy", verts.cpu().numpy())
    _write_animation(out, frames)
    _plot_losses(out / "loss.png", history)
    summary = dict(
        config=asdict(cfg),
        iou=iou,
        iou_held_out_views=iou_held,
        final_loss=history[-1] if history else None,
        steps_run=cfg.steps - start,
        seconds=elapsed,
        seconds_per_step=elapsed / max(1, cfg.steps - start),
        mesh_radius=float(verts.norm(dim=-1).max()),
        files=dict(mesh="mesh.obj", animation="fit.gif", loss_curve="loss.png", checkpoint="checkpoint.pt"),
        available_renderers=renderers.available(),
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _write_animation(out: Path, frames: list[np.ndarray]) -> None:
    import imageio.v2 as imageio

    if not frames:
        return
    imageio.mimsave(out / "fit.gif", frames, duration=0.1, loop=0)
    try:
        big = [np.kron(f, np.ones((2, 2, 1), dtype=np.uint8)) for f in frames]  # even sizes for H.264
        imageio.mimsave(out / "fit.mp4", big, fps=10, macro_block_size=1)
    except Exception as exc:  # no ffmpeg: the GIF is still there
        (out / "fit.mp4.txt").write_text(f"MP4 not written: {exc}\n")


def _plot_losses(path: Path, history: list[dict]) -> None:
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
