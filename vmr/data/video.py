"""Ground-truth videos: one animal moving through its animation under a smooth camera path.

``vmr data video --asset ro_me/flamingo --out DIR --frames 100 --size 128 [--renderer mitsuba|fast]``

Camera path (world frame of the normalised asset, +y up, head +z): an orbit (``orbit_degrees``
of azimuth over the whole video, starting at a random azimuth), elevation oscillating about
``elevation`` by ``elevation_swing``, a dolly (distance x (1 + ``dolly`` sin)), and a small
smooth jitter (sum of two low-frequency sines per angle, ``jitter_degrees``). The light is fixed
in the world and the background is one full-frame photograph for the whole video, cropped with
each frame's crop record, so lighting and background stay consistent over time. The animation
advances ``mesh.fps / fps`` clip frames per video frame (real time).

Each frame is framed by the project's one crop rule (:mod:`vmr.data.crop`, no jitter), as real
videos are (:mod:`vmr.data.realvideo`).

Layout of DIR (read by :class:`vmr.data.dataset.RenderedVideo`)::

    index.json          {"kind": "video", "version": 1, "config": {...}, "asset", "category",
                         "num_frames", "fps", "size", "keypoint_names", "eval_frames" [0, 10, ...],
                         "light": {...}}
    frames/00000.png    RGB crops, (S, S)
    masks/00000.png     {0, 255} z-buffer masks of the GT mesh
    video.mp4           the frames (H.264, imageio-ffmpeg)
    annotations.json    {"frames": [{"index", "frame_time", "camera": {as in collections},
                                     "keypoints": {"names", "uv", "visible", "present"}}]}
    meshes.npz          vertices (N, V, 3) float32 world, faces (F, 3) int32, frame_times (N,)
                        (every frame; ``eval_frames`` are the ones Chamfer is computed on)
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmr.data.collection import (
    ViewConfig,
    fit_distance,
    orbit_camera,
    prepare_asset,
    random_light,
    render_view,
    save_png,
)  # fmt: skip


@dataclass
class VideoConfig(ViewConfig):
    asset: str = "ro_me/flamingo"
    frames: int = 100
    seed: int = 0
    fps: float = 25.0
    orbit_degrees: float = 150.0
    elevation: float = 15.0
    elevation_swing: float = 10.0
    distance: float = 1.5
    dolly: float = 0.15
    jitter_degrees: float = 1.0
    eval_every: int = 10
    anim_speed: float | None = None


def camera_path(cfg: VideoConfig, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, dict]]:
    """[(R, t, {azimuth, elevation, distance})] for every frame: orbit + dolly + smooth jitter."""
    n = cfg.frames
    az0 = rng.uniform(0, 360)
    direction = rng.choice([-1.0, 1.0])
    ph = rng.uniform(0, 2 * math.pi, 6)
    d0 = fit_distance(cfg.fov_degrees, 1.0) * cfg.distance
    out = []
    for i in range(n):
        a = i / max(n - 1, 1)
        w = 2 * math.pi * a

        def jit(k, w=w):
            return cfg.jitter_degrees * (0.6 * math.sin(3 * w + ph[k]) + 0.4 * math.sin(7 * w + ph[k + 3]))

        az = az0 + direction * cfg.orbit_degrees * a + jit(0)
        el = cfg.elevation + cfg.elevation_swing * math.sin(w + ph[1]) + jit(1)
        dist = d0 * (1 + cfg.dolly * math.sin(w + ph[2]))
        roll = jit(2)
        R, t = orbit_camera(az, el, dist, (0.0, 0.0, 0.0), roll)
        out.append((R, t, {"azimuth": az, "elevation": el, "distance": dist, "roll": roll}))
    return out


def write_video(cfg: VideoConfig, out, data_root=None, mesh=None, progress: bool = True, mp4: bool = True) -> dict:
    """Render the video described by ``cfg`` into ``out`` (layout in the module docstring); returns the index.

    ``mesh`` (an AnimatedMesh) replaces loading ``cfg.asset`` (tests). Deterministic given ``cfg.seed``.
    """
    from tqdm import tqdm

    from vmr.data.backgrounds import make_background_source

    if cfg.frames < 1:
        raise ValueError(f"frames={cfg.frames}: expected >= 1")
    cfg.check()
    out = Path(out)
    asset = prepare_asset(cfg.asset, data_root, mesh)
    rng = np.random.default_rng([int(cfg.seed), 7])
    path = camera_path(cfg, rng)
    light = random_light(rng, path[0][2]["azimuth"])
    bg = None
    if cfg.background != "none":
        bg = make_background_source(cfg.background, data_root).sample(rng, cfg.frame_size)
    # inputs are loaded before anything is written: a failed load leaves no folder behind
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(parents=True, exist_ok=True)
    speed = cfg.anim_speed if cfg.anim_speed is not None else float(asset.mesh.fps) / cfg.fps
    t0 = rng.uniform(0, max(asset.mesh.num_frames, 1))
    frames_ann, verts_all, times, rgbs = [], [], [], []
    seed0 = int(rng.integers(0, 2**31 - 1 - cfg.frames))
    for i in tqdm(range(cfg.frames), desc=f"video {cfg.asset} -> {out}", disable=not progress):
        ft = float((t0 + speed * i) % max(asset.mesh.num_frames, 1))
        verts = asset.mesh.frame(ft).astype(np.float32)
        R, t, view = path[i]
        v = render_view(asset, verts, asset.colors, R, t, cfg, light, bg, seed=seed0 + i)
        save_png(out / "frames" / f"{i:05d}.png", v["rgb"])
        save_png(out / "masks" / f"{i:05d}.png", v["mask"])
        rgbs.append((np.clip(v["rgb"], 0, 1) * 255 + 0.5).astype(np.uint8))
        frames_ann.append({"index": i, "frame_time": ft, "camera": v["camera"], "keypoints": v["keypoints"],
                           "view": view})  # fmt: skip
        verts_all.append(verts)
        times.append(ft)
    np.savez_compressed(out / "meshes.npz", vertices=np.stack(verts_all), faces=asset.faces.astype(np.int32),
                        frame_times=np.asarray(times, np.float32))  # fmt: skip
    (out / "annotations.json").write_text(json.dumps({"frames": frames_ann}))
    if mp4:
        import imageio.v2 as imageio

        with imageio.get_writer(out / "video.mp4", fps=cfg.fps, codec="libx264", quality=8,
                                macro_block_size=1, ffmpeg_log_level="error") as w:  # fmt: skip
            for im in rgbs:
                w.append_data(im)
    index = {
        "kind": "video", "version": 1, "config": cfg.to_dict(), "asset": cfg.asset,
        "category": asset.mesh.category, "num_frames": cfg.frames, "fps": cfg.fps, "size": cfg.size,
        "keypoint_names": asset.keypoint_names, "keypoint_indices": asset.keypoint_indices.tolist(),
        "eval_frames": list(range(0, cfg.frames, max(cfg.eval_every, 1))), "light": light.to_dict(),
        "mp4": "video.mp4" if mp4 else None,
    }  # fmt: skip
    (out / "index.json").write_text(json.dumps(index, indent=1))
    return index
