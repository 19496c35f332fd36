"""What ``vmr adapt`` writes (one folder per run), from an :class:`vmr.adapt.adapt.AdaptResult`.

- ``meshes/{name}.obj`` + ``.mtl`` + ``.png`` (adapted) and ``meshes_before/...`` (untuned model):
  per-frame textured meshes in the canonical frame (:func:`vmr.io.mesh.write_textured_obj`, the UV
  texture of :func:`vmr.model.predict.uv_texture`: the frame's crop sampled by its predicted flow);
- ``predictions.json``: per frame the name, frame index, reporting window, whether its mask was
  withheld, the crop record, and before / after the camera vector (scale, t_x, t_y, q_w, q_x, q_y,
  q_z: ``renderers.WeakPerspectiveCamera`` in the crop's NDC, the video's camera offset applied
  after) and the basis coefficients beta; the kept azimuth offset and the hypotheses' scores;
- ``masks_before/{name}.png``, ``masks_after/{name}.png``: the meshes' hard silhouettes (the crop's
  S x S pixel centres inside a projected face) pasted back through each item's
  crop box at the full frame size ({0, 255}), so any DAVIS tool can score them;
- ``metrics.json``: mask IoU (at the crop, against the input masks) per frame and averaged over the
  withheld frames (``interpolation``: the honest score) and over the frames trained on
  (``oracle``: they were targets), before and after; J, F and temporal consistency
  (:mod:`vmr.eval.video`, :func:`video_metrics`) before and after;
- ``video.mp4`` (imageio-ffmpeg, H.264): per frame two rows, before and after, of input | rendered
  overlay (shaded mesh, opacity 0.6) | the mesh from a fixed left side view (one camera for the
  whole video, framing the mean adapted mesh); ``contact.png``: up to 4 such frames side by side;
- ``animation.glb``: one mesh (the template's topology, split on the UV seam), a morph target per
  frame (POSITION offsets from frame 0), an animation keying target k at time k / fps (STEP), the
  visibility-weighted mean texture of the adapted frames (:func:`mean_texture`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from vmr.checkpoint import atomic_write_text
from vmr.data.crop import CropRecord
from vmr.eval.iou import mask_iou, silhouette_masks
from vmr.model.model import CategoryModel
from vmr.model.predict import PredictConfig, render_shaded, side_camera, to_uint8, uv_texture
from vmr.model.uv import export_uvs

OVERLAY_OPACITY = 0.6
CONTACT_FRAMES = 4
CHUNK = 16


def _crop_record(result, i: int) -> CropRecord:
    f = result.frames
    h, w = (int(v) for v in f.frame_sizes[i])
    return CropRecord(tuple(float(v) for v in f.crop_boxes[i]), f.size, (h, w))


@torch.no_grad()
def rendered_silhouettes(preds, faces: torch.Tensor, size: int, renderer: str, z_offset: float,
                         device="cpu") -> torch.Tensor:  # fmt: skip
    """(N, S, S) bool on the CPU: the predictions' hard silhouettes (:func:`vmr.eval.iou.silhouette_masks`:
    pixel centres inside a projected face), rendered on ``device`` (where ``renderer`` runs: a CUDA-only
    backend cannot render CPU tensors)."""
    dev = torch.device(device)
    out = []
    for s in range(0, preds.verts.shape[0], CHUNK):
        sl = slice(s, s + CHUNK)
        cam = preds.camera(z_offset, sl).to(dev)
        sil = silhouette_masks(preds.verts[sl].to(dev), faces.to(dev), cam, size, renderer)
        out.append(sil.cpu())
    return torch.cat(out)


def write_masks(result, silhouettes: torch.Tensor, folder: Path) -> list[np.ndarray]:
    """Each (S, S) silhouette pasted back at its frame's full size as ``folder/{name}.png`` ({0, 255});
    returns the N full-size (H, W) bool masks."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, name in enumerate(result.frames.names):
        full = _crop_record(result, i).uncrop_mask(silhouettes[i].numpy())
        Image.fromarray(full.astype(np.uint8) * 255).save(folder / f"{name}.png")
        out.append(full)
    return out


def _mean_or_none(values: torch.Tensor) -> float | None:
    return float(values.mean()) if values.numel() else None


def mask_metrics(result, silhouettes: dict[str, torch.Tensor]) -> dict:
    """Mask IoU at the crop, before and after: per frame, and means over withheld / trained-on / all frames."""
    target = result.frames.masks > 0.5
    held = result.withheld
    out = {"definition": "hard IoU of the rendered silhouette (S x S crop) with the input mask",
           "frames": {"withheld": int(held.sum()), "trained_on": int((~held).sum())}}  # fmt: skip
    for stage, sil in silhouettes.items():
        iou = mask_iou(sil, target)
        out[stage] = {"interpolation": _mean_or_none(iou[held]), "oracle": _mean_or_none(iou[~held]),
                      "all": float(iou.mean()), "per_frame": [float(v) for v in iou]}  # fmt: skip
    return out


def video_metrics(result, silhouettes: dict[str, torch.Tensor], full: dict[str, list[np.ndarray]],
                  gt_masks=None) -> dict:  # fmt: skip
    """J / F (:func:`vmr.eval.video.video_report`) and temporal consistency
    (:func:`vmr.eval.video.consistency_report`) before and after; {} without ``vmr.eval.video``.

    J and F compare the full-frame silhouettes with ``gt_masks`` (N (H, W) bool full-frame masks)
    when given ("protocol_frame": "full frame"), else the crop silhouettes with the input crop masks
    ("crop"; F's tolerance is then that of the crop's diagonal). The untuned model never trained on
    a mask (its groups say "untrained"); after adaptation the frames not withheld are "oracle".
    """
    try:
        from vmr.eval import video as vv
    except ImportError:
        return {}
    held = torch.nonzero(result.withheld).reshape(-1).tolist()
    boxes = result.frames.crop_boxes.double().numpy()
    out = {"protocol_frame": "full frame" if gt_masks is not None else "crop"}
    for stage, preds in (("before", result.before), ("after", result.after)):
        if gt_masks is not None:
            shapes = {m.shape for m in full[stage]} | {np.asarray(m).shape for m in gt_masks}
            if len(shapes) != 1:
                raise ValueError(f"gt_masks: the frames have several sizes {sorted(shapes)}")
            pred, gt = np.stack(full[stage]), np.stack([np.asarray(m, dtype=bool) for m in gt_masks])
        else:
            pred, gt = silhouettes[stage].numpy(), result.frames.masks.numpy() > 0.5
        report = vv.video_report(pred, gt, held, trained_on_masks=stage == "after")
        out[stage] = {"J": report["J"], "F": report["F"], "protocol": report["protocol"], "groups": report["groups"],
                      "tolerance_px": report["tolerance_px"], "per_frame": report["per_frame"],
                      "consistency": vv.consistency_report(preds.cam, boxes, preds.verts)["pred"]}  # fmt: skip
    return out


# ------------------------------------------------------------------------------ meshes and JSON


def frame_textures(result, preds, size: tuple[int, int]):
    """Yield (i, (H, W, 3) uint8) UV textures: frame i's crop sampled by its predicted flow."""
    images = result.frames.images
    for s in range(0, images.shape[0], CHUNK):
        sl = slice(s, s + CHUNK)
        tex = uv_texture(preds.flow[sl], images[sl], size)
        for k in range(tex.shape[0]):
            yield s + k, to_uint8(tex[k])


def write_meshes(result, model: CategoryModel, preds, folder: Path) -> list[Path]:
    """``folder/{name}.obj`` (+ .mtl, .png) per frame."""
    from vmr.io.mesh import write_textured_obj

    folder.mkdir(parents=True, exist_ok=True)
    uvs = export_uvs(model.template_vertices.cpu(), model.faces.cpu())
    faces = model.faces.cpu().numpy()
    paths = []
    for i, texture in frame_textures(result, preds, result.config.texture_size):
        obj, _, _ = write_textured_obj(folder / f"{result.frames.names[i]}.obj", preds.verts[i].numpy(), faces,
                                       uvs.vt.numpy(), texture, uvs.face_vt.numpy())  # fmt: skip
        paths.append(obj)
    return paths


def predictions_record(result) -> dict:
    def cam(v):
        v = v.double()
        return {"scale": float(v[0]), "translation": v[1:3].tolist(), "quaternion": v[3:7].tolist(),
                "vector": v.tolist()}  # fmt: skip

    frames = []
    for i, name in enumerate(result.frames.names):
        frames.append({
            "name": name, "frame_index": result.frames.frame_indices[i], "position": i,
            "window": result.reporting[i], "withheld": bool(result.withheld[i]),
            "crop": _crop_record(result, i).to_dict(),
            "before": {"camera": cam(result.before.cam[i]), "beta": result.before.beta[i].double().tolist()},
            "after": {"camera": cam(result.after.cam[i]), "beta": result.after.beta[i].double().tolist()},
        })  # fmt: skip
    return {
        "camera_convention": "renderers.WeakPerspectiveCamera in the crop's NDC (x right, y up), vector (scale, "
                             "t_x, t_y, q_w, q_x, q_y, q_z); 'after' includes the video's azimuth offset",
        "z_offset": result.z_offset, "azimuth_offset_degrees": result.azimuth,
        "hypothesis_scores": {f"{360.0 * k / len(result.hypothesis_scores):g}": s
                              for k, s in enumerate(result.hypothesis_scores)},
        "windows": [{"index": w.index, "start": w.start, "stop": w.stop} for w in result.windows],
        "frames": frames,
    }  # fmt: skip


# ------------------------------------------------------------------------------ video


def _panel_size(result) -> int:
    p = max(int(result.config.display_size), result.frames.size)
    return p + (p % 2)  # H.264 4:2:0 wants even sides


@torch.no_grad()
def video_frames(result, model: CategoryModel) -> list[np.ndarray]:
    """(2P, 3P, 3) uint8 per frame: rows before / after of input | overlay | fixed side view."""
    p, faces, cfg = _panel_size(result), model.faces.cpu(), PredictConfig()
    crops = [cv2.resize(to_uint8(img), (p, p), interpolation=cv2.INTER_LINEAR) for img in result.frames.images]
    side_cam = side_camera(result.after.verts.mean(0, keepdim=True), result.z_offset)
    rows = {}
    for stage, preds in (("before", result.before), ("after", result.after)):
        overlays, sides = [], []
        for s in range(0, len(crops), CHUNK):
            sl = slice(s, s + CHUNK)
            verts = preds.verts[sl]
            rgba = render_shaded(verts, faces, preds.camera(result.z_offset, sl), p, result.renderer, cfg)
            side = render_shaded(verts, faces, side_cam, p, result.renderer, cfg, background=(1.0, 1.0, 1.0))
            for k in range(verts.shape[0]):
                a = OVERLAY_OPACITY * rgba[k, 3:4].permute(1, 2, 0).numpy()
                crop = crops[s + k].astype(np.float32)
                colour = 255.0 * rgba[k, :3].permute(1, 2, 0).numpy()
                overlays.append(np.clip(crop * (1 - a) + colour * a + 0.5, 0, 255).astype(np.uint8))
                sides.append(to_uint8(side[k, :3]))
        rows[stage] = (overlays, sides)
    out = []
    for i, crop in enumerate(crops):
        lines = []
        for stage in ("before", "after"):
            row = np.concatenate((crop, rows[stage][0][i], rows[stage][1][i]), axis=1)
            cv2.putText(row, stage, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
            lines.append(row)
        out.append(np.concatenate(lines, axis=0))
    return out


def write_mp4(frames: list[np.ndarray], path: Path, fps: float) -> Path:
    import imageio.v2 as imageio

    with imageio.get_writer(path, fps=fps, codec="libx264", quality=8, macro_block_size=1,
                            ffmpeg_log_level="error") as w:  # fmt: skip
        for f in frames:
            w.append_data(f)
    return path


def write_contact_sheet(frames: list[np.ndarray], path: Path) -> Path:
    """Up to :data:`CONTACT_FRAMES` video frames (evenly spaced) side by side."""
    pick = sorted({int(round(v)) for v in np.linspace(0, len(frames) - 1, min(len(frames), CONTACT_FRAMES))})
    Image.fromarray(np.concatenate([frames[i] for i in pick], axis=1)).save(path)
    return path


# ------------------------------------------------------------------------------ animated GLB


@torch.no_grad()
def mean_texture(result, model: CategoryModel, preds, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8: the frames' UV textures averaged with visibility weights.

    A UV pixel's weight in frame i is 1 when the texel nearest it in UV (of the model's texel
    table) is visible in frame i (:meth:`vmr.model.objective.Objective.texel_visibility`: the
    z-buffer sees it at its projected pixel), else 0; pixels no frame sees take the plain mean.
    """
    from types import SimpleNamespace

    from scipy.spatial import cKDTree

    from vmr.model.objective import Objective, ObjectiveConfig
    from vmr.model.uv import uv_pixel_centres

    objective = Objective(ObjectiveConfig(renderer=result.renderer), model.cpu(), result.frames.size, "cpu")
    table = model.table.cpu().reshape(-1, 2).numpy()  # (F T, 2) UV grid units
    centres = uv_pixel_centres(size[0], size[1]).reshape(-1, 2).numpy()
    nearest = torch.from_numpy(cKDTree(table).query(centres)[1]).long()  # (H W,) texel per UV pixel
    total = np.zeros((size[0] * size[1], 3), np.float64)
    weight = np.zeros((size[0] * size[1], 1), np.float64)
    plain = np.zeros_like(total)
    for i, texture in frame_textures(result, preds, size):
        rec = SimpleNamespace(verts=preds.verts[i:i + 1], camera=preds.camera(result.z_offset, slice(i, i + 1)))
        seen = objective.texel_visibility(model, rec).reshape(-1)[nearest].numpy().astype(np.float64)[:, None]
        colours = texture.reshape(-1, 3).astype(np.float64)
        total += seen * colours
        weight += seen
        plain += colours
    n = preds.verts.shape[0]
    mean = np.where(weight > 0, total / np.maximum(weight, 1e-12), plain / n)
    return np.clip(mean + 0.5, 0, 255).astype(np.uint8).reshape(size[0], size[1], 3)


def write_animated_glb(path: Path, verts: np.ndarray, faces: np.ndarray, vt: np.ndarray, face_vt: np.ndarray,
                       vertex: np.ndarray, texture: np.ndarray, fps: float) -> Path:  # fmt: skip
    """One mesh with a morph target per frame, keyed in time (pygltflib).

    verts (N, V, 3) per-frame vertices; faces (F, 3); vt (T, 2) OBJ texture coordinates (v up),
    face_vt (F, 3) the vt of each corner, vertex (T,) the vertex of each vt (the glTF vertices are
    the T split vertices); texture (H, W, 3) uint8. Concretely, glTF vertex t of frame k is
    POSITION[t] + target_k.POSITION[t] = verts[k, vertex[t]]; TEXCOORD_0 = (vt_x, 1 - vt_y);
    the animation sets weights e_k (one-hot) at time k / fps with STEP interpolation.
    """
    import io

    import pygltflib as g

    verts = np.asarray(verts, np.float32)
    n = verts.shape[0]
    positions = verts[:, vertex]  # (N, T, 3)
    base = positions[0]
    blob = bytearray()
    views, accessors = [], []

    def add(array: np.ndarray, component: int, kind: str, target: int | None = None, minmax: bool = False) -> int:
        while len(blob) % 4:
            blob.append(0)
        data = np.ascontiguousarray(array).tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        count = array.shape[0]
        extra = {}
        if minmax:
            flat = array.reshape(count, -1)
            extra = {"min": flat.min(0).tolist(), "max": flat.max(0).tolist()}
        accessors.append(g.Accessor(bufferView=len(views) - 1, componentType=component, count=count, type=kind,
                                    **extra))  # fmt: skip
        return len(accessors) - 1

    idx = add(np.asarray(face_vt, np.uint32).reshape(-1), g.UNSIGNED_INT, g.SCALAR, g.ELEMENT_ARRAY_BUFFER)
    pos = add(base, g.FLOAT, g.VEC3, g.ARRAY_BUFFER, minmax=True)
    uv = np.stack((vt[:, 0], 1.0 - vt[:, 1]), 1).astype(np.float32)
    tex = add(uv, g.FLOAT, g.VEC2, g.ARRAY_BUFFER)
    targets = [{"POSITION": add(positions[k] - base, g.FLOAT, g.VEC3, g.ARRAY_BUFFER, minmax=True)} for k in range(n)]
    times = add((np.arange(n, dtype=np.float32) / np.float32(fps)), g.FLOAT, g.SCALAR, minmax=True)
    weights = add(np.eye(n, dtype=np.float32).reshape(-1), g.FLOAT, g.SCALAR)
    png = io.BytesIO()
    Image.fromarray(np.asarray(texture, np.uint8)).save(png, format="PNG")
    while len(blob) % 4:
        blob.append(0)
    views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(png.getvalue())))
    blob.extend(png.getvalue())
    primitive = g.Primitive(attributes=g.Attributes(POSITION=pos, TEXCOORD_0=tex), indices=idx, material=0,
                            targets=targets)  # fmt: skip
    gltf = g.GLTF2(
        asset=g.Asset(generator="vmr adapt", version="2.0"), scene=0, scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(mesh=0, name="adapted")],
        meshes=[g.Mesh(primitives=[primitive], weights=[0.0] * n,
                       extras={"targetNames": [f"frame{k:05d}" for k in range(n)]})],
        materials=[g.Material(pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=0), metallicFactor=0.0, roughnessFactor=1.0), doubleSided=True)],
        textures=[g.Texture(sampler=0, source=0)], samplers=[g.Sampler()],
        images=[g.Image(bufferView=len(views) - 1, mimeType="image/png")],
        animations=[g.Animation(name="video", samplers=[g.AnimationSampler(input=times, output=weights,
                                                                           interpolation="STEP")],
                                channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(
                                    node=0, path="weights"))])],
        accessors=accessors, bufferViews=views, buffers=[g.Buffer(byteLength=len(blob))],
    )  # fmt: skip
    gltf.set_binary_blob(bytes(blob))
    path = Path(path)
    gltf.save_binary(str(path))
    return path


# ------------------------------------------------------------------------------ all of it


def write_outputs(result, model: CategoryModel, gt_masks=None, progress: bool = True) -> dict:
    """Write every output of the module docstring into ``result.out``; fills ``result.metrics`` /
    ``result.files`` and returns the files {kind: path relative to the folder}.

    gt_masks: None, or the N full-frame (H, W) bool masks J and F are scored on (:func:`video_metrics`).
    The model is moved to the CPU.
    """
    out = Path(result.out)
    model = model.cpu().eval()
    faces = model.faces.cpu()
    files: dict = {}
    sil = {stage: rendered_silhouettes(p, faces, result.frames.size, result.renderer, result.z_offset,
                                       result.config.device)
           for stage, p in (("before", result.before), ("after", result.after))}  # fmt: skip
    full = {}
    for stage in sil:
        full[stage] = write_masks(result, sil[stage], out / f"masks_{stage}")
        files[f"masks_{stage}"] = f"masks_{stage}/"
    write_meshes(result, model, result.after, out / "meshes")
    write_meshes(result, model, result.before, out / "meshes_before")
    files.update(meshes="meshes/", meshes_before="meshes_before/")
    atomic_write_text(out / "predictions.json", json.dumps(predictions_record(result), indent=1))
    files["predictions"] = "predictions.json"
    metrics = {"mask_iou": mask_metrics(result, sil), "renderer": result.renderer,
               "azimuth_offset_degrees": result.azimuth, "part_loss": result.part_loss,
               "seconds_adapting": result.seconds, "time_budget": result.budget,
               "windows": result.log}  # fmt: skip
    metrics["video"] = video_metrics(result, sil, full, gt_masks)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1, default=_json_default))
    files["metrics"] = "metrics.json"
    frames = video_frames(result, model)
    write_mp4(frames, out / "video.mp4", result.config.fps)
    write_contact_sheet(frames, out / "contact.png")
    files.update(video="video.mp4", contact="contact.png")
    uvs = export_uvs(model.template_vertices.cpu(), model.faces.cpu())
    texture = mean_texture(result, model, result.after, result.config.texture_size)
    write_animated_glb(out / "animation.glb", result.after.verts.numpy(), faces.numpy(), uvs.vt.numpy(),
                       uvs.face_vt.numpy(), uvs.vertex.numpy(), texture, result.config.fps)  # fmt: skip
    files["glb"] = "animation.glb"
    result.metrics, result.files = metrics, files
    if progress:
        print(format_metrics(metrics))
        print(f"wrote {', '.join(files.values())} to {out}")
    return files


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, torch.Tensor):
        return x.tolist()
    return str(x)


def format_metrics(metrics: dict) -> str:
    """A small table: mask IoU, J and F by group, and the consistency terms, before / after."""
    m = metrics["mask_iou"]
    lines = [f"{'':<34}{'before':>10}{'after':>10}"]
    for key, label in (("interpolation", "withheld frames"), ("oracle", "trained-on (oracle)"), ("all", "all")):
        lines.append(f"{'mask IoU, ' + label:<34}{_fmt(m['before'][key]):>10}{_fmt(m['after'][key]):>10}")
    v = metrics.get("video") or {}
    if "before" in v:
        for group, label in (("interpolation", "withheld"), ("all", "all")):
            for k in ("J", "F"):
                b, a = v["before"]["groups"].get(group, {}), v["after"]["groups"].get(group, {})
                lines.append(f"{k + ', ' + label + ' (' + v['protocol_frame'] + ')':<34}{_fmt(b.get(k)):>10}"
                             f"{_fmt(a.get(k)):>10}")  # fmt: skip
        for k in v["before"]["consistency"]:
            lines.append(f"{k:<34}{_fmt(v['before']['consistency'][k]):>10}{_fmt(v['after']['consistency'][k]):>10}")
    return "\n".join(lines)


def _fmt(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"
