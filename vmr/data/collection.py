"""Rendered single-view image collections of a category (the paper's training data).

``vmr data collection --assets ro_me/eagle,ro_me/owl --out DIR --n 64 --size 128 [--renderer mitsuba|fast]``

Each sample: a random animation frame of one asset (assets taken round-robin), a random view
(azimuth any, elevation -20..45 deg, roll +-10 deg, distance and aim-point jitter), colour
jitter (HSV), lighting jitter (ambient, strength, direction), a photographic background
(:mod:`vmr.data.backgrounds`), framed by the project's one crop rule (:mod:`vmr.data.crop`:
padded square around the silhouette's bounding box, with a small scale / shift jitter) and
rendered directly at the crop (the camera's K is the crop's, so nothing is resampled).

Layout of DIR (read lazily by :class:`vmr.data.dataset.RenderedCollection`)::

    config.json              the generation config (a resume checks it matches)
    index.json               {"kind": "collection", "version": 1, "config": {...},
                              "assets": {name: {"category", "topology", "num_frames", "num_vertices",
                                                "num_faces", "keypoint_names", "keypoint_indices",
                                                "held_out"}},
                              "splits": {"train": [ids], "val": [...], "test": [...]},
                              "samples": [{"id", "asset", "split", "frame_time"}]}
    samples/ID.rgb.png       (S, S) RGB, 8-bit sRGB
    samples/ID.mask.png      (S, S) {0, 255}: hard z-buffer coverage of the GT mesh at pixel centres
    samples/ID.mesh.npz      vertices (V, 3) float32 world (the normalised asset at frame_time),
                             faces (F, 3) int32
    samples/ID.json          {"id", "asset", "category", "split", "frame_time",
                              "camera": {"K" (3x3, of the crop), "R" (3x3), "t" (3,), "image_size" [S, S],
                                         "K_full", "frame_size" [H, W], "crop": CropRecord dict,
                                         "weak_perspective": {"scale", "translation" [2], "quaternion" [4]
                                                              (w, x, y, z), "z0"}},
                              "keypoints": {"names": [...], "uv": [[u, v], ...] (crop pixels),
                                            "visible": [0/1, ...], "present": [0/1, ...]},
                              "light": {...}, "renderer": "fast" | "mitsuba", "background": str}
                             (written last: its presence marks the sample complete, for resume)

Cameras are OpenCV (x right, y down, z forward; pixel centre of column c at u = c), i.e.
``renderers.cameras.PerspectiveCamera(K, R, t, (S, S))``. The weak-perspective parameters are
those of ``renderers.cameras.weak_perspective`` that best match it (linearised at the depth z0
of the mesh's centre): ``x_ndc = s (R' P)_x + t_x`` with ``R' = diag(1, -1, -1) R``.

Keypoint visibility: a keypoint (a mesh vertex, ``vmr.data.keypoints.keypoints_for``) is visible
when it projects inside the image and its pixel, or one of its 8 neighbours (keypoints are often
extreme vertices, right on the silhouette), is in the mask with a z-buffer depth within
``0.04 * radius + 2 * pixel footprint`` of the keypoint's camera depth.

Splits: assets named by ``hold_out`` (matched by bare name, case-insensitive: "horse" holds out
ro_me/horse, glb/Horse and quaternius/Horse) go entirely to "test"; for the others, each sample
draws its split with probabilities ``split_fractions`` and then its animation time from that
split's own part of the clip (train: the first 80 % of the clip, val: the next 10 %, test: the
last 10 %), so val / test poses are unseen in training.

Determinism: sample i uses ``numpy.random.default_rng([seed, i])`` only, so a run is the same
whatever was skipped on resume.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from renderers import cameras as C
from vmr.data.crop import CropRecord, record_for_bbox
from vmr.data.render_fast import Light, render_fast, surface_colors
from vmr.data.types import SPLITS

#: Fractions of a clip's timeline reserved for each split (in this order along the clip).
SPLIT_TIMELINE = {"train": (0.0, 0.8), "val": (0.8, 0.9), "test": (0.9, 1.0)}
MIN_SIZE = 8  # the smallest crop or frame side in pixels


@dataclass
class ViewConfig:
    """How cameras, lights and colours are drawn (shared by collections and videos)."""

    size: int = 128
    frame_size: int = 512
    fov_degrees: float = 30.0
    elevation_degrees: tuple[float, float] = (-20.0, 45.0)
    roll_degrees: float = 10.0
    distance_factor: tuple[float, float] = (1.2, 1.8)
    aim_jitter: float = 0.25
    padding: float = 0.15
    crop_scale_jitter: float = 0.1
    crop_shift_jitter: float = 0.05
    hue_jitter: float = 0.03
    saturation_jitter: float = 0.15
    value_jitter: float = 0.15
    renderer: str = "mitsuba"
    spp: int = 32
    zbuffer: str = "auto"
    background: str = "mixed"

    def to_dict(self) -> dict:
        """The config as plain JSON values (tuples become lists), as stored in config.json / index.json."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def check(self) -> None:
        """ValueError naming the first setting that cannot make images (run before anything is written)."""
        for name in ("size", "frame_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < MIN_SIZE:
                raise ValueError(f"{name}={v!r}: expected an integer >= {MIN_SIZE} (pixels)")


@dataclass
class CollectionConfig(ViewConfig):
    assets: list[str] = field(default_factory=list)
    n: int = 64
    seed: int = 0
    hold_out: list[str] = field(default_factory=list)
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)

    def check(self) -> None:
        """:meth:`ViewConfig.check`, and a positive number of samples."""
        super().check()
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"n={self.n!r}: expected a positive number of samples")


# ---------------------------------------------------------------------------------------------
# assets


def asset_groups() -> dict[str, list[str]]:
    """Group aliases accepted by ``--assets`` (e.g. "ro_me_birds").

    "procedural_birds" is the procedural bird of each of ``registry.TRAINING_SEEDS`` (1..8):
    eight identities of one topology; seed 0 (``registry.DEMO_SEED``) is left for ``vmr demo``.
    "procedural_quadrupeds" is the procedural quadruped of the same seeds (bare names
    ``quadruped@N``, so ``--hold-out quadruped@3`` holds out one of them and no bird).
    "procedural_waders" is the procedural bird's wader build of the same seeds (``wader@N``).
    """
    from vmr.data import registry as reg

    return {
        "ro_me_birds": [f"ro_me/{n}" for n in reg.RO_ME_BIRDS] + ["ro_me/flamingo"],
        "ro_me_quadrupeds": [f"ro_me/{n}" for n in reg.RO_ME_QUADRUPEDS] + ["ro_me/goat", "ro_me/elk"],
        "quaternius": [f"quaternius/{n}" for n in reg.QUATERNIUS],
        "procedural_birds": [reg.procedural_name("bird", s) for s in reg.TRAINING_SEEDS],
        "procedural_quadrupeds": [reg.procedural_name("quadruped", s) for s in reg.TRAINING_SEEDS],
        "procedural_waders": [reg.procedural_name("wader", s) for s in reg.TRAINING_SEEDS],
    }


def expand_assets(spec) -> list[str]:
    """"a,b,group" or a list -> asset names, groups and seed ranges ("procedural/bird@1..8")
    expanded, order kept, duplicates dropped."""
    from vmr.data.registry import expand_seed_range

    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    groups = asset_groups()
    out = []
    for s in items:
        for n in groups.get(s) or expand_seed_range(s):
            if n not in out:
                out.append(n)
    if not out:
        raise ValueError("no assets given (e.g. --assets ro_me/eagle,ro_me/owl or --assets ro_me_birds)")
    return out


def bare_name(asset: str) -> str:
    """"ro_me/horse" -> "horse", "quaternius/Fox/Gallop" -> "fox", "procedural/quadruped@3" -> "quadruped@3"
    (the animal, lower case)."""
    parts = str(asset).strip("/").split("/")
    if parts[0].lower() == "quaternius" and len(parts) > 1:
        return parts[1].lower()
    return parts[-1].lower()


@dataclass
class PreparedAsset:
    """A normalised asset (radius 1, centred) with its keypoints and colours."""

    name: str
    mesh: object
    keypoint_names: list[str]
    keypoint_indices: np.ndarray
    colors: tuple[str, np.ndarray]

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.mesh.faces, np.int64)


def prepare_asset(name: str, data_root=None, mesh=None) -> PreparedAsset:
    """Load (unless ``mesh`` is given), normalise to unit radius and look up keypoints."""
    from vmr.data.assets import normalize

    if mesh is None:
        from vmr.data.registry import load_asset

        mesh = load_asset(name, data_root=data_root)
    mesh = normalize(mesh)
    try:
        from vmr.data.keypoints import keypoints_for

        names, idx = keypoints_for(mesh)
    except (ImportError, ValueError, KeyError):
        names, idx = [], np.zeros(0, np.int64)
    colors = surface_colors(
        {"vertex_colors": mesh.vertex_colors, "face_colors": mesh.face_colors, "uvs": mesh.uvs,
         "texture": mesh.texture}, len(mesh.vertices), len(mesh.faces))  # fmt: skip
    return PreparedAsset(name, mesh, list(names), np.asarray(idx, np.int64), colors)


# ---------------------------------------------------------------------------------------------
# cameras, lights, colours


def rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])


def _f64(x, *shape) -> torch.Tensor:
    """numpy / list -> float64 tensor of ``shape`` (the batch of 1 of renderers.cameras)."""
    return torch.as_tensor(np.asarray(x, np.float64)).reshape(*shape)


def look_at_cv(eye, target, up=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV world -> camera (R (3, 3), t (3,)) of a camera at ``eye`` looking at ``target``.

    ``renderers.cameras.look_at`` in float64; where ``up`` is parallel to the view, +z is used instead.
    """
    R, t = C.look_at(_f64(eye, 1, 3), _f64(target, 1, 3), _f64(up, 1, 3), fallback_up=_f64((0.0, 0.0, 1.0), 1, 3))
    return R[0].numpy(), t[0].numpy()


def orbit_camera(azimuth_deg, elevation_deg, distance, target=(0, 0, 0), roll_deg=0.0):
    """R, t of a camera at (azimuth about +y from +z, elevation) and ``distance`` from ``target``, rolled."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    target = np.asarray(target, np.float64)
    eye = target + distance * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    R, _ = look_at_cv(eye, target)
    R = rot_z(roll_deg) @ R
    return R, -R @ eye


def intrinsics(fov_degrees: float, frame_size: int) -> np.ndarray:
    """Centred K (3, 3) of a square frame whose field of view is ``fov_degrees`` (``intrinsics_from_fov``)."""
    return C.intrinsics_from_fov(fov_degrees, (frame_size, frame_size), dtype=torch.float64)[0].numpy()


def fit_distance(fov_degrees: float, radius: float = 1.0) -> float:
    """Distance at which a sphere of ``radius`` just fills the field of view."""
    return radius / math.sin(math.radians(fov_degrees) / 2)


def project(points, K, R, t) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points -> (N, 2) pixel (u, v) and (N,) camera depth (``renderers.cameras.pinhole``, float64)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    uvz = C.pinhole(_f64(pts, 1, len(pts), 3), _f64(K, 1, 3, 3), _f64(R, 1, 3, 3), _f64(t, 1, 3))[0].numpy()
    return uvz[:, :2], uvz[:, 2]


def weak_perspective_params(K, R, t, size: int, centre) -> dict:
    """Weak-perspective (scale, translation, quaternion) matching an OpenCV camera near ``centre``.

    ``renderers.cameras.WeakPerspectiveCamera.from_opencv`` on an S x S image (float64): scale =
    2 f / (S z0), t_x = (2 f t_x / z0 + 2 c_x + 1 - S) / S, t_y = (S - 1 - 2 c_y - 2 f t_y / z0) / S
    and the quaternion of diag(1, -1, -1) R, with z0 the camera depth of ``centre`` (also returned).
    """
    K, R, t, centre = _f64(K, 1, 3, 3), _f64(R, 1, 3, 3), _f64(t, 1, 3), _f64(centre, 1, 3)
    cam = C.WeakPerspectiveCamera.from_opencv(K, R, t, (size, size), centre)
    z0 = float(C.pinhole(centre[:, None], K, R, t)[0, 0, 2])
    return {"scale": float(cam.scale[0]), "translation": [float(v) for v in cam.translation[0]],
            "quaternion": [float(v) for v in cam.quaternion[0]], "z0": z0}  # fmt: skip


def jitter_colors(colors: tuple[str, np.ndarray], rng, cfg: ViewConfig) -> tuple[str, np.ndarray]:
    """HSV jitter of a colour table: one hue shift and saturation / value factors for the whole animal."""
    kind, col = colors
    hsv = cv2.cvtColor(np.asarray(col, np.float32).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + 360.0 * rng.uniform(-cfg.hue_jitter, cfg.hue_jitter)) % 360.0
    hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(1 - cfg.saturation_jitter, 1 + cfg.saturation_jitter), 0, 1)
    hsv[..., 2] = np.clip(hsv[..., 2] * rng.uniform(1 - cfg.value_jitter, 1 + cfg.value_jitter), 0, 1)
    return kind, cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(-1, 3).astype(np.float32)


def random_light(rng, azimuth_deg: float) -> Light:
    """A light from above, on the camera's side (within +-100 deg of it in azimuth)."""
    az = math.radians(azimuth_deg + rng.uniform(-100, 100))
    el = math.radians(rng.uniform(25, 80))
    d = (math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az))
    return Light(direction=d, ambient=float(rng.uniform(0.3, 0.55)), diffuse=float(rng.uniform(0.5, 0.85)))


# ---------------------------------------------------------------------------------------------
# one view


def keypoint_visibility(kp_uv, kp_depth, present, mask, depth, K, reach: int = 1) -> np.ndarray:
    """(K,) bool: the keypoint's pixel, or one within ``reach`` pixels of it (keypoints are often
    extreme vertices, right on the silhouette), is in the mask and has a z-buffer depth within
    ``0.04 + 2 z / f`` of the keypoint's depth z (radius 1 after normalisation; z / f is one
    pixel's footprint)."""
    h, w = mask.shape
    vis = np.zeros(len(kp_uv), bool)
    f = float(np.asarray(K)[0, 0])
    for k, ((u, v), z) in enumerate(zip(kp_uv, kp_depth)):
        if not present[k] or not (-0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5):
            continue
        c, r = int(round(u)), int(round(v))
        r0, r1, c0, c1 = max(r - reach, 0), min(r + reach + 1, h), max(c - reach, 0), min(c + reach + 1, w)
        m = mask[r0:r1, c0:c1]
        d = depth[r0:r1, c0:c1]
        vis[k] = bool((m & (np.abs(d - z) <= 0.04 + 2.0 * z / f)).any())
    return vis


def render_view(asset: PreparedAsset, vertices, colors, R, t, cfg: ViewConfig, light: Light, background,
                crop_jitter=(1.0, (0.0, 0.0)), seed: int = 0, record: CropRecord | None = None) -> dict:  # fmt: skip
    """Frame (crop rule), render and annotate one view of ``vertices`` (V, 3) seen by R, t.

    ``background`` is (S, S, 3), or a full-frame (frame_size, frame_size, 3) image that is cropped
    with the view's record (videos), or None. Returns rgb, mask, depth, record, camera dict and
    keypoints dict.
    """
    K_full = intrinsics(cfg.fov_degrees, cfg.frame_size)
    used = np.unique(asset.faces)
    uv, z = project(vertices[used], K_full, R, t)
    if (z <= 0.05).any():
        raise ValueError("part of the mesh is behind the camera; increase distance_factor")
    if record is None:
        bbox = (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max())
        record = record_for_bbox(bbox, cfg.size, (cfg.frame_size, cfg.frame_size), cfg.padding,
                                 scale_jitter=crop_jitter[0], shift_jitter=crop_jitter[1])  # fmt: skip
    K = record.crop_intrinsics(K_full)
    bg = background
    if bg is not None and bg.shape[0] != cfg.size:
        bg = record.crop_image(bg, border="reflect")
    if cfg.renderer == "fast":
        out = render_fast(vertices, asset.faces, colors, K, R, t, cfg.size, light, bg, renderer=cfg.zbuffer)
    elif cfg.renderer == "mitsuba":
        from vmr.data.render_mitsuba import render_mitsuba

        out = render_mitsuba(vertices, asset.faces, colors, K, R, t, cfg.size, light, bg, spp=cfg.spp, seed=seed,
                             renderer=cfg.zbuffer)  # fmt: skip
    else:
        raise ValueError(f"renderer={cfg.renderer!r}: expected 'fast' or 'mitsuba'")
    present = asset.keypoint_indices >= 0
    kp_pts = vertices[np.where(present, asset.keypoint_indices, 0)]
    kp_uv, kp_z = project(kp_pts, K, R, t) if len(kp_pts) else (np.zeros((0, 2)), np.zeros(0))
    vis = keypoint_visibility(kp_uv, kp_z, present, out["mask"], out["depth"], K)
    kp_uv = np.where(present[:, None], kp_uv, 0.0)
    lo, hi = vertices[used].min(0), vertices[used].max(0)
    camera = {
        "K": K.tolist(), "R": np.asarray(R).tolist(), "t": np.asarray(t).reshape(3).tolist(),
        "image_size": [cfg.size, cfg.size], "K_full": K_full.tolist(), "frame_size": [cfg.frame_size] * 2,
        "crop": record.to_dict(), "weak_perspective": weak_perspective_params(K, R, t, cfg.size, (lo + hi) / 2),
    }  # fmt: skip
    keypoints = {"names": asset.keypoint_names, "uv": kp_uv.tolist(), "visible": vis.astype(int).tolist(),
                 "present": present.astype(int).tolist()}  # fmt: skip
    return {"rgb": out["rgb"], "mask": out["mask"], "depth": out["depth"], "record": record, "camera": camera,
            "keypoints": keypoints}  # fmt: skip


def save_png(path, rgb_or_mask) -> None:
    a = np.asarray(rgb_or_mask)
    if a.dtype == bool:
        a = a.astype(np.uint8) * 255
    elif a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)
    Image.fromarray(a).save(path)


def save_mesh(path, vertices, faces) -> None:
    np.savez_compressed(path, vertices=np.asarray(vertices, np.float32), faces=np.asarray(faces, np.int32))


# ---------------------------------------------------------------------------------------------
# collections


def is_held_out(asset: str, hold_out) -> bool:
    names = {h.strip().lower() for h in hold_out if h.strip()}
    return bare_name(asset) in names or asset.lower() in names


def plan_sample(i: int, cfg: CollectionConfig, asset: str, num_frames: int):
    """(rng, split, frame_time) of sample i: deterministic in (seed, i)."""
    rng = np.random.default_rng([int(cfg.seed), int(i)])
    if is_held_out(asset, cfg.hold_out):
        split, (a, b) = "test", (0.0, 1.0)
    else:
        p = np.asarray(cfg.split_fractions, float)
        split = SPLITS[int(rng.choice(3, p=p / p.sum()))]
        a, b = SPLIT_TIMELINE[split]
    frame_time = float(rng.uniform(a, b) * max(num_frames, 1))
    return rng, split, frame_time


def make_sample(i: int, asset: PreparedAsset, cfg: CollectionConfig, bg_source) -> dict:
    """Draw and render sample i (not written)."""
    rng, split, frame_time = plan_sample(i, cfg, asset.name, asset.mesh.num_frames)
    verts = asset.mesh.frame(frame_time).astype(np.float32)
    az = rng.uniform(0, 360)
    el = rng.uniform(*cfg.elevation_degrees)
    roll = rng.uniform(-cfg.roll_degrees, cfg.roll_degrees)
    dist = fit_distance(cfg.fov_degrees, 1.0) * rng.uniform(*cfg.distance_factor)
    aim = rng.uniform(-cfg.aim_jitter, cfg.aim_jitter, 3)
    R, t = orbit_camera(az, el, dist, aim, roll)
    light = random_light(rng, az)
    colors = jitter_colors(asset.colors, rng, cfg)
    jit = (float(np.exp(rng.uniform(-cfg.crop_scale_jitter, cfg.crop_scale_jitter))),
           tuple(rng.uniform(-cfg.crop_shift_jitter, cfg.crop_shift_jitter, 2).tolist()))  # fmt: skip
    bg = bg_source.sample(rng, cfg.size) if bg_source is not None else None
    seed = int(rng.integers(0, 2**31 - 1))
    view = render_view(asset, verts, colors, R, t, cfg, light, bg, jit, seed)
    view.update(split=split, frame_time=frame_time, light=light, verts=verts,
                view={"azimuth": az, "elevation": el, "roll": roll, "distance": dist})  # fmt: skip
    return view


def sample_id(i: int) -> str:
    return f"{i:06d}"


def write_collection(cfg: CollectionConfig, out, data_root=None, progress: bool = True, meshes: dict | None = None,
                     overwrite: bool = False) -> dict:  # fmt: skip
    """Render ``cfg.n`` samples into ``out`` (layout in the module docstring); returns the index.

    Existing complete samples are skipped (resume) when ``out/config.json`` matches ``cfg``; a
    different config raises ``ValueError`` unless ``overwrite``. ``meshes`` maps asset names to
    AnimatedMesh objects to use instead of loading them (tests).
    """
    from tqdm import tqdm

    from vmr.data.backgrounds import make_background_source

    cfg.check()
    out = Path(out)
    cfg_d = cfg.to_dict()
    cfg_path = out / "config.json"
    if cfg_path.exists() and not overwrite:
        old = json.loads(cfg_path.read_text())
        if old != cfg_d:
            diff = sorted(k for k in set(old) | set(cfg_d) if old.get(k) != cfg_d.get(k))
            raise ValueError(f"{out} holds a collection made with another config (differs in {diff}); "
                             "use another --out or pass --overwrite (overwrite=True)")  # fmt: skip
    names = expand_assets(cfg.assets)
    unmatched = [h for h in cfg.hold_out if h.strip() and not any(is_held_out(n, [h]) for n in names)]
    if unmatched:
        raise ValueError(f"hold_out {unmatched} names none of the assets {sorted({bare_name(n) for n in names})}")
    meshes = meshes or {}
    prepared = {n: prepare_asset(n, data_root, meshes.get(n)) for n in names}
    bg_source = make_background_source(cfg.background, data_root) if cfg.background != "none" else None
    # inputs are loaded before anything is written: a failed load leaves no folder behind
    (out / "samples").mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(json.dumps(cfg_d, indent=1))
    samples = []
    todo = 0
    for i in tqdm(range(cfg.n), desc=f"collection -> {out}", disable=not progress):
        name = names[i % len(names)]
        asset = prepared[name]
        sid = sample_id(i)
        meta_path = out / "samples" / f"{sid}.json"
        if meta_path.exists():
            meta = json.loads(meta_path.read_text())
        else:
            todo += 1
            s = make_sample(i, asset, cfg, bg_source)
            stem = out / "samples" / sid
            save_png(f"{stem}.rgb.png", s["rgb"])
            save_png(f"{stem}.mask.png", s["mask"])
            save_mesh(f"{stem}.mesh.npz", s["verts"], asset.faces)
            meta = {"id": sid, "asset": name, "category": asset.mesh.category, "split": s["split"],
                    "frame_time": s["frame_time"], "camera": s["camera"], "keypoints": s["keypoints"],
                    "light": s["light"].to_dict(), "view": s["view"], "renderer": cfg.renderer,
                    "background": cfg.background}  # fmt: skip
            tmp = meta_path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(meta))
            tmp.replace(meta_path)
        samples.append({"id": sid, "asset": name, "split": meta["split"], "frame_time": meta["frame_time"]})
    index = {
        "kind": "collection", "version": 1, "config": cfg_d,
        "assets": {n: {"category": a.mesh.category, "topology": a.mesh.topology, "num_frames": a.mesh.num_frames,
                       "num_vertices": len(a.mesh.vertices), "num_faces": len(a.mesh.faces),
                       "keypoint_names": a.keypoint_names, "keypoint_indices": a.keypoint_indices.tolist(),
                       "held_out": is_held_out(n, cfg.hold_out)} for n, a in prepared.items()},
        "splits": {sp: [s["id"] for s in samples if s["split"] == sp] for sp in SPLITS},
        "samples": samples,
        "rendered_now": todo,
    }  # fmt: skip
    (out / "index.json").write_text(json.dumps(index, indent=1))
    return index
