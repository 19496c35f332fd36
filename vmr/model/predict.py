"""``vmr predict``: meshes, textures, cameras and pictures from single images with a trained model.

``vmr predict [--checkpoint C | --category bird|quadruped] IMAGE... [--mask M...] [--box x0,y0,x1,y1]
--out DIR [--renderer auto] [--device cpu] [--image-size S]``

Framing (the project's one crop rule, :mod:`vmr.data.crop`): with a mask, the padded square around
the mask's box (without ``--mask`` or ``--box``, an image with a partly transparent alpha channel,
e.g. a background-removed cutout, is its own mask: crop source "alpha"); with a box (the object's
tight box, continuous pixel edges x0, y0, x1, y1), the padded square around it; otherwise the whole
image as one square (side max(H, W), centred, no padding; the part outside the image is black, as
the rule's "constant" border). The crop is resampled to S x S (the model's input size:
``--image-size``, else the model file's ``meta["image_size"]``, else :data:`DEFAULT_IMAGE_SIZE`).

Per image (file stem N, made unique when two inputs share one), in ``--out``:

- ``N.mesh.obj`` + ``N.mesh.mtl`` + ``N.mesh.png`` (:func:`vmr.io.mesh.write_textured_obj`): the
  mesh in the canonical frame (+y up, head toward +z), texture coordinates of
  :func:`vmr.model.uv.export_uvs` (OBJ: origin bottom left), and the UV texture image: the input
  crop sampled by the predicted texture flow at every pixel centre of the full UV grid (row 0 is
  the +y pole, the left and right edges the seam at the back);
- ``N.mesh.glb``: the same textured mesh as binary glTF (:func:`vmr.io.mesh.write_glb`: vertices
  split on the seam; TEXCOORD_0 origin top left, which trimesh writes from the OBJ coordinates);
- ``N.overlay.png``: the input at full size with the mesh rendered by the predicted camera,
  Lambert-shaded (light fixed in the camera frame), semi-transparent: rendered at the crop (grown
  by ``overlay_margin`` so that nothing is cut at its edge, at up to ``overlay_max_size`` pixels)
  and pasted back through that crop record;
- ``N.side.png``: the mesh from its left side (+x toward the viewer), orthographic, shaded;
- ``N.json``: the crop (source, box, size, frame size), the camera (scale, translation,
  quaternion w-first, z offset: ``renderers.WeakPerspectiveCamera`` in the crop's NDC, x right,
  y up), the basis coefficients beta, the mask IoU of the mesh's hard silhouette when a mask was given,
  the files; with ``--camera-hypotheses N`` (a mask needed) each azimuth's mask IoU and the one kept.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

import renderers
from renderers.cameras import WeakPerspectiveCamera, quaternion_to_matrix
from vmr.data.crop import DEFAULT_PADDING, CropRecord, record_for_bbox, record_for_mask
from vmr.data.imageio import read_alpha, read_mask, read_rgb
from vmr.errors import one_line
from vmr.eval.iou import mask_iou, silhouette_masks

from .camera_offset import azimuth_quaternion, with_camera_offset
from .model import CategoryModel, Reconstruction
from .uv import export_uvs, flow_to_texture, uv_pixel_centres

#: Shipped model files live in ``models/{category}.pt`` at the project root.
CATEGORIES = ("bird", "quadruped")
#: Input size when neither ``--image-size`` nor the model file's meta gives one.
DEFAULT_IMAGE_SIZE = 128
#: Display renders are sharper than the training objective's: sigma = objective's / this, so a
#: silhouette edge is about a third of a pixel wide instead of about one pixel.
DISPLAY_SHARPNESS = 10.0


@dataclass(frozen=True)
class PredictConfig:
    """Settings of :class:`Predictor`.

    image_size: S of the model's input crops (None: the model's ``meta["image_size"]``, else
    :data:`DEFAULT_IMAGE_SIZE`). renderer: backend name or "auto". padding: the crop rule's
    padding around a mask or box. texture_size: (H, W) of the UV texture image. overlay_opacity:
    the mesh's opacity over the input. overlay_margin / overlay_max_size: the overlay renders the
    crop box grown by the margin about its centre, at its size in input pixels (at least S, at
    most overlay_max_size; :func:`overlay_view`). side_size: the side view's side. colour: the
    mesh's albedo in the overlay and side view. light_dir: toward the light, in the camera frame
    (x right, y up, +z toward the viewer); ambient, diffuse: the Lambert terms. camera_hypotheses: n > 1
    turns the predicted camera by the n azimuths 360 k / n about the mesh's up axis
    (:mod:`vmr.model.camera_offset`) and keeps the one whose silhouette best matches the input's mask
    (needs a mask; 1: the model's camera as predicted).
    """

    image_size: int | None = None
    renderer: str = "auto"
    device: str = "cpu"
    padding: float = DEFAULT_PADDING
    texture_size: tuple[int, int] = (256, 512)
    overlay_opacity: float = 0.6
    overlay_max_size: int = 512
    overlay_margin: float = 2.0
    side_size: int = 256
    colour: tuple[float, float, float] = (0.62, 0.72, 0.88)
    light_dir: tuple[float, float, float] = (0.3, 0.5, 1.0)
    ambient: float = 0.45
    diffuse: float = 0.55
    camera_hypotheses: int = 1

    def __post_init__(self):
        n = self.camera_hypotheses
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"PredictConfig.camera_hypotheses={n!r}: expected a positive integer (1: none)")
        for name in ("overlay_max_size", "side_size") + (("image_size",) if self.image_size is not None else ()):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 8:
                raise ValueError(f"PredictConfig.{name}={v!r}: expected an integer >= 8")
        ts = self.texture_size
        if not (isinstance(ts, (tuple, list)) and len(ts) == 2 and all(isinstance(s, int) and s >= 2 for s in ts)):
            raise ValueError(f"PredictConfig.texture_size={ts!r}: expected (H, W), integers >= 2")
        if not 0.0 <= self.overlay_opacity <= 1.0:
            raise ValueError(f"PredictConfig.overlay_opacity={self.overlay_opacity!r}: expected a number in [0, 1]")
        if not self.overlay_margin >= 1.0:
            raise ValueError(f"PredictConfig.overlay_margin={self.overlay_margin!r}: expected >= 1")
        if self.padding < 0:
            raise ValueError(f"PredictConfig.padding={self.padding!r}: expected >= 0")


# ------------------------------------------------------------------------------ inputs


def project_root() -> Path:
    """The source tree's root (the folder holding ``vmr/`` and ``models/``)."""
    return Path(__file__).resolve().parents[2]


def resolve_model_path(checkpoint=None, category: str | None = None, root=None) -> Path:
    """The model file of ``--checkpoint`` or ``--category``; exactly one must be given.

    Raises ValueError (neither / both / unknown category) or FileNotFoundError naming the file,
    and for a category the ``--checkpoint`` alternative.
    """
    if (checkpoint is None) == (category is None):
        raise ValueError("give exactly one of --checkpoint FILE and --category " + "|".join(CATEGORIES))
    if checkpoint is not None:
        path = Path(checkpoint)
        if not path.is_file():
            raise FileNotFoundError(f"--checkpoint {checkpoint}: no such file")
        return path
    if category not in CATEGORIES:
        raise ValueError(f"--category {category!r}: expected one of {CATEGORIES}")
    path = Path(root or project_root()) / "models" / f"{category}.pt"
    if not path.is_file():
        raise FileNotFoundError(f"no shipped {category} model: {path} does not exist; train one with `vmr train` "
                                "and pass it with --checkpoint FILE")  # fmt: skip
    return path


def load_predictor_model(path, device="cpu") -> CategoryModel:
    """:func:`vmr.model.io.load_model`, with a one-line ValueError naming the file when it fails."""
    from .io import load_model

    try:
        return load_model(path, device)
    except ValueError as exc:  # vmr.errors.CheckpointError (unreadable file) or not a model file
        raise ValueError(f"{path}: cannot load a model ({one_line(exc)})") from exc
    except (KeyError, RuntimeError, TypeError) as exc:  # a readable dict that does not rebuild a model
        raise ValueError(f"{path}: cannot load a model ({type(exc).__name__}: {one_line(exc)})") from exc


def parse_box(text: str) -> tuple[float, float, float, float]:
    """"x0,y0,x1,y1" -> 4 floats with x1 > x0 and y1 > y0 (ValueError naming the text otherwise)."""
    try:
        box = tuple(float(p) for p in str(text).split(","))
    except ValueError:
        box = ()
    if len(box) != 4 or not all(map(math.isfinite, box)) or not (box[2] > box[0] and box[3] > box[1]):
        raise ValueError(f"--box {text!r}: expected x0,y0,x1,y1 (pixels) with x1 > x0 and y1 > y0")
    return box  # type: ignore[return-value]


@dataclass
class InputImage:
    """One input: path, rgb (H, W, 3) uint8, and either a mask (H, W) bool or a tight box, or neither;
    mask_source: "mask" (a mask file) or "alpha" (the image's own alpha channel)."""

    path: Path
    rgb: np.ndarray
    mask: np.ndarray | None = None
    box: tuple[float, float, float, float] | None = None
    mask_source: str = "mask"


def read_inputs(images, masks=None, boxes=None) -> list[InputImage]:
    """Read and check every input before any work: files exist and decode, masks match their images.

    Args:
        images: N image paths. masks: None or N mask paths (one per image). boxes: None, one box
            for every image, or N boxes ("x0,y0,x1,y1" strings or 4-tuples).

    Raises FileNotFoundError / ValueError with a one-line message naming the file or argument.
    """
    images = [Path(p) for p in images]
    if not images:
        raise ValueError("no input images given")
    masks = list(masks or [])
    boxes = [b if isinstance(b, tuple) else parse_box(b) for b in (boxes or [])]
    if masks and len(masks) != len(images):
        raise ValueError(f"--mask: got {len(masks)} masks for {len(images)} images (give one per image)")
    if boxes and len(boxes) not in (1, len(images)):
        raise ValueError(f"--box: got {len(boxes)} boxes for {len(images)} images (give one, or one per image)")
    if masks and boxes:
        raise ValueError("give --mask or --box, not both")
    out = []
    for i, path in enumerate(images):
        if path.is_dir():
            raise ValueError(f"image {path} is a folder: give image files (e.g. {path}/*.png)")
        if not path.is_file():
            raise FileNotFoundError(f"image {path}: no such file")
        rgb = read_rgb(path)  # ValueError "cannot read image ..." when it does not decode
        inp = InputImage(path, rgb)
        if masks:
            mpath = Path(masks[i])
            if not mpath.is_file():
                raise FileNotFoundError(f"mask {mpath}: no such file")
            m = read_mask(mpath)
            if m.shape != rgb.shape[:2]:
                raise ValueError(f"mask {mpath} is {m.shape[1]}x{m.shape[0]} but image {path} is "
                                 f"{rgb.shape[1]}x{rgb.shape[0]} (W x H); they must match")  # fmt: skip
            if not m.any():
                raise ValueError(f"mask {mpath} is empty (no foreground pixel); cannot crop around it")
            inp.mask = m
        elif boxes:
            inp.box = boxes[0] if len(boxes) == 1 else boxes[i]
            x0, y0, x1, y1 = inp.box
            h, w = rgb.shape[:2]
            if x1 <= -0.5 or y1 <= -0.5 or x0 >= w - 0.5 or y0 >= h - 0.5:
                raise ValueError(f"--box {x0:g},{y0:g},{x1:g},{y1:g} lies outside image {path} ({w}x{h}, W x H)")
        else:
            inp.mask = read_alpha(path)
            inp.mask_source = "alpha"
        out.append(inp)
    return out


def crop_for(inp: InputImage, size: int, padding: float = DEFAULT_PADDING) -> tuple[CropRecord, str]:
    """The crop record of an input by the one crop rule, and its source ("mask", "alpha", "box" or "image")."""
    h, w = inp.rgb.shape[:2]
    if inp.mask is not None:
        return record_for_mask(inp.mask, size, padding), inp.mask_source
    if inp.box is not None:
        return record_for_bbox(inp.box, size, (h, w), padding), "box"
    # the whole frame's edges, made square about its centre with no padding
    return record_for_bbox((-0.5, -0.5, w - 0.5, h - 0.5), size, (h, w), padding=0.0), "image"


# ------------------------------------------------------------------------------ rendering


def display_settings(size: int, background=(0.0, 0.0, 0.0)) -> renderers.RasterSettings:
    """Vertex-colour settings for display renders of side ``size`` (sharper than training's)."""
    from .objective import default_sigma

    return renderers.RasterSettings(image_size=int(size), sigma=default_sigma(size) / DISPLAY_SHARPNESS, gamma=1e-4,
                                    texture_type="vertex", background=tuple(background))  # fmt: skip


def shaded_colours(verts: torch.Tensor, faces: torch.Tensor, quaternion: torch.Tensor, config: PredictConfig):
    """(B, F, 3, 3) Lambert-shaded vertex textures of a uniform albedo, lit in the camera frame.

    verts (B, V, 3) canonical frame; quaternion (B, 4) the camera rotation (w first). Concretely the
    normals are those of ``verts @ R(q)^T`` (camera frame), so ``config.light_dir`` is fixed to the view.
    """
    cam_verts = verts @ quaternion_to_matrix(quaternion).transpose(1, 2)
    albedo = torch.tensor(config.colour, dtype=verts.dtype, device=verts.device).expand(*verts.shape[:2], 3)
    tex = renderers.face_vertices(albedo, faces)
    return renderers.shading.shade_vertex_textures(tex, cam_verts, faces, config.light_dir, config.ambient,
                                                   config.diffuse).clamp(0, 1)  # fmt: skip


def side_camera(verts: torch.Tensor, z_offset: float, fill: float = 0.85) -> WeakPerspectiveCamera:
    """Orthographic camera of the left side (+x toward the viewer, head to the image's left) framing
    verts (1, V, 3): the rotated mesh's box centred, its longer side spanning ``fill`` of the image."""
    half = math.sqrt(0.5)  # rotation by -90 degrees about +y: q = (cos 45, 0, -sin 45, 0)
    q = verts.new_tensor([[half, 0.0, -half, 0.0]])
    rotated = verts[0] @ quaternion_to_matrix(q)[0].T
    lo, hi = rotated[:, :2].amin(0), rotated[:, :2].amax(0)
    scale = 2.0 * fill / float((hi - lo).max().clamp(min=1e-6))
    return WeakPerspectiveCamera(verts.new_tensor([scale]), (-scale * (lo + hi) / 2)[None], q, z_offset)


def render_shaded(verts, faces, camera, size: int, renderer: str, config: PredictConfig, background=(0.0, 0.0, 0.0)):
    """(B, 4, size, size) RGBA of the shaded meshes (see :func:`shaded_colours`); no gradient."""
    mr = renderers.MeshRenderer(display_settings(size, background), renderer=renderer)
    with torch.no_grad():
        return mr(verts, faces, shaded_colours(verts, faces, camera.quaternion, config), camera)


def overlay_view(record: CropRecord, camera: WeakPerspectiveCamera, config: PredictConfig):
    """The overlay's render: the crop box grown ``config.overlay_margin`` times about its centre (so a
    mesh reaching past the crop is not cut), at its side in input pixels (at least the crop's size S,
    at most ``overlay_max_size``), and the camera that shows there what ``camera`` shows in the crop.

    Returns (CropRecord of the grown box, WeakPerspectiveCamera). Concretely, crop NDC p and grown
    NDC p' of one frame point satisfy p' = p / k (k = the margin), so the camera's scale and
    translation are divided by k.
    """
    k = float(config.overlay_margin)
    x0, y0, x1, y1 = record.box
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, k * (x1 - x0) / 2
    size = int(min(config.overlay_max_size, max(record.size, round(2 * half))))
    grown = CropRecord((cx - half, cy - half, cx + half, cy + half), size, record.frame_size)
    return grown, WeakPerspectiveCamera(camera.scale / k, camera.translation / k, camera.quaternion, camera.z_offset)


def paste_render(frame: np.ndarray, rgba: np.ndarray, record: CropRecord, opacity: float) -> np.ndarray:
    """Composite a crop render over the full frame through its crop record.

    frame (H, W, 3) uint8; rgba (S', S', 4) float in [0, 1] rendered at ``record`` (size S').
    Concretely, with C, A the render warped to the frame (bilinear, zero outside the box):
    ``out = frame (1 - opacity A) + 255 opacity A C``, rounded to uint8.
    """
    if rgba.shape[:2] != (record.size, record.size):
        raise ValueError(f"render of shape {rgba.shape}: expected ({record.size}, {record.size}, 4)")
    h, w = record.frame_size
    inverse = cv2.invertAffineTransform(record.affine())
    warped = cv2.warpAffine(np.ascontiguousarray(rgba, dtype=np.float32), inverse, (w, h), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip
    a = opacity * np.clip(warped[..., 3:4], 0, 1)
    out = frame.astype(np.float32) * (1 - a) + 255.0 * a * np.clip(warped[..., :3], 0, 1)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def to_uint8(image: torch.Tensor) -> np.ndarray:
    """(C, H, W) float in [0, 1] -> (H, W, C) uint8."""
    return (image.detach().permute(1, 2, 0).cpu().numpy().clip(0, 1) * 255 + 0.5).astype(np.uint8)


def uv_texture(flow: torch.Tensor, crop: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """The UV texture image: (B, 2, Huv, Wuv) flow, (B, 3, S, S) crops -> (B, 3, H, W).

    Concretely, ``out[b, :, r, c]`` is the crop sampled where the flow (bilinear at the centre of
    UV pixel (r, c) of an H x W grid, :func:`vmr.model.uv.uv_pixel_centres`) points: the same
    sampling as the model's surface texels (:func:`vmr.model.uv.flow_to_texture`), on a full grid.
    """
    centres = uv_pixel_centres(size[0], size[1], flow.dtype, flow.device)  # (H, W, 2) used as an (F, T, 2) table
    return flow_to_texture(flow, crop, centres).permute(0, 3, 1, 2)


# ------------------------------------------------------------------------------ prediction


@dataclass
class ImagePrediction:
    """What :meth:`Predictor.predict` gives for one input (every array on the CPU).

    record / source: the crop. crop (S, S, 3) uint8. verts (V, 3) canonical frame; faces (F, 3).
    camera (7,) = (scale, t_x, t_y, q_w, q_x, q_y, q_z); beta (N_b,). texture (Ht, Wt, 3) uint8 UV
    image. overlay (H, W, 3) uint8; side (side, side, 3) uint8. mask_iou: render vs the given mask
    (crop), or None. extras: more fields of the JSON ("camera_hypotheses" when they were tried).
    """

    input: InputImage
    record: CropRecord
    source: str
    crop: np.ndarray
    verts: np.ndarray
    faces: np.ndarray
    camera: np.ndarray
    beta: np.ndarray
    texture: np.ndarray
    overlay: np.ndarray
    side: np.ndarray
    mask_iou: float | None = None
    extras: dict = field(default_factory=dict)


class Predictor:
    """A loaded model and what rendering its predictions needs.

    Args:
        model: a :class:`CategoryModel` (moved to ``config.device``, eval mode).
        config: :class:`PredictConfig`.
        source: where the model came from (recorded in the JSON).
    """

    def __init__(self, model: CategoryModel, config: PredictConfig | None = None, source: str = ""):
        from renderers.auto import resolve

        self.config = config or PredictConfig()
        self.device = torch.device(self.config.device)
        self.model = model.to(self.device).eval()
        self.source = str(source)
        meta = getattr(model, "meta", {}) or {}
        self.image_size = int(self.config.image_size or meta.get("image_size") or DEFAULT_IMAGE_SIZE)
        self.renderer = resolve(self.config.renderer, self.device)
        self.uvs = export_uvs(model.template_vertices.cpu(), model.faces.cpu())

    @torch.no_grad()
    def reconstruct(self, crop: np.ndarray) -> tuple[Reconstruction, torch.Tensor]:
        """(S, S, 3) uint8 crop -> (the model's :class:`Reconstruction` of batch 1, the (1, 3, S, S) input)."""
        image = torch.from_numpy(np.ascontiguousarray(crop.transpose(2, 0, 1))).float().div(255.0)[None]
        image = image.to(self.device)
        return self.model(image), image

    @torch.no_grad()
    def predict(self, inp: InputImage) -> ImagePrediction:
        cfg, s = self.config, self.image_size
        record, source = crop_for(inp, s, cfg.padding)
        crop = record.crop_image(inp.rgb, border="constant")
        rec, image = self.reconstruct(crop)
        faces = self.model.faces
        mask = None if inp.mask is None else torch.from_numpy(record.crop_mask(inp.mask))[None].to(self.device)
        hypotheses = iou = None  # iou: the render's silhouette at the model's input size against the cropped mask
        if cfg.camera_hypotheses > 1:
            if mask is None:
                raise ValueError(f"{inp.path}: camera hypotheses are scored against a mask; give --mask (or a "
                                 "cutout with alpha) for every image, or --camera-hypotheses 1")  # fmt: skip
            rec, hypotheses, iou = self.best_azimuth(rec, mask)
        elif mask is not None:
            iou = self.silhouette_iou(rec, mask)
        texture = to_uint8(uv_texture(rec.prediction.flow, image, cfg.texture_size)[0])
        big, camera = overlay_view(record, rec.camera, cfg)
        rgba = render_shaded(rec.verts, faces, camera, big.size, self.renderer, cfg)[0]
        overlay = paste_render(inp.rgb, rgba.permute(1, 2, 0).cpu().numpy(), big, cfg.overlay_opacity)
        side_cam = side_camera(rec.verts, rec.camera.z_offset)
        side = render_shaded(rec.verts, faces, side_cam, cfg.side_size, self.renderer, cfg, background=(1.0, 1.0, 1.0))
        return ImagePrediction(inp, record, source, crop, rec.verts[0].cpu().numpy(), faces.cpu().numpy(),
                               rec.prediction.cam[0].cpu().numpy(), rec.prediction.beta[0].cpu().numpy(), texture,
                               overlay, to_uint8(side[0, :3]), iou,
                               {} if hypotheses is None else {"camera_hypotheses": hypotheses})  # fmt: skip

    def silhouette_iou(self, rec: Reconstruction, mask: torch.Tensor) -> float:
        """IoU of the mesh's hard silhouette (:func:`vmr.eval.iou.silhouette_masks`) at the model's input size
        with the (1, S, S) bool crop mask."""
        sil = silhouette_masks(rec.verts, self.model.faces, rec.camera, self.image_size, self.renderer)
        return float(mask_iou(sil, mask)[0])

    def best_azimuth(self, rec: Reconstruction, mask: torch.Tensor) -> tuple[Reconstruction, dict, float]:
        """``rec`` turned by the azimuth (of ``config.camera_hypotheses``) whose silhouette best matches ``mask``,
        {"azimuth_degrees", "mask_iou" (one per azimuth), "kept_degrees"} and the kept turn's mask IoU; ties keep
        the smaller azimuth."""
        n = self.config.camera_hypotheses
        azimuths = [360.0 * k / n for k in range(n)]
        turned = [with_camera_offset(rec, azimuth_quaternion(a, rec.verts.dtype, rec.verts.device)) for a in azimuths]
        scores = [self.silhouette_iou(r, mask) for r in turned]
        best = int(np.argmax(scores))
        info = {"azimuth_degrees": azimuths, "mask_iou": scores, "kept_degrees": azimuths[best]}
        return turned[best], info, scores[best]

    def write(self, pred: ImagePrediction, out, stem: str) -> dict:
        """Write the files of one prediction into ``out`` (module docstring); returns the JSON record."""
        from vmr.io.mesh import write_glb, write_textured_obj

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        obj, mtl, png = write_textured_obj(out / f"{stem}.mesh.obj", pred.verts, pred.faces, self.uvs.vt.numpy(),
                                           pred.texture, self.uvs.face_vt.numpy())  # fmt: skip
        glb = write_glb(out / f"{stem}.mesh.glb", pred.verts, pred.faces, uvs=self.uvs.vt.numpy(), texture=pred.texture,
                        face_uvs=self.uvs.face_vt.numpy())  # fmt: skip
        names = {"obj": obj.name, "mtl": mtl.name, "texture": png.name, "glb": glb.name,
                 "overlay": f"{stem}.overlay.png", "side": f"{stem}.side.png", "json": f"{stem}.json"}  # fmt: skip
        Image.fromarray(pred.overlay).save(out / names["overlay"])
        Image.fromarray(pred.side).save(out / names["side"])
        cam = pred.camera.astype(np.float64)
        record = {
            "image": str(pred.input.path),
            "frame_size": [int(v) for v in pred.record.frame_size],
            "crop": {"source": pred.source, **pred.record.to_dict()},
            "camera": {"scale": float(cam[0]), "translation": cam[1:3].tolist(), "quaternion": cam[3:7].tolist(),
                       "z_offset": float(self.model.z_offset), "vector": cam.tolist(),
                       "convention": "renderers.WeakPerspectiveCamera in the crop's NDC (x right, y up); "
                                     "quaternion real part first"},  # fmt: skip
            "beta": pred.beta.astype(np.float64).tolist(),
            "mesh": {"vertices": int(len(pred.verts)), "faces": int(len(pred.faces)),
                     "frame": "canonical: +y up, head toward +z, left toward +x"},  # fmt: skip
            "mask_iou": pred.mask_iou,
            **pred.extras,
            "image_size": self.image_size,
            "renderer": self.renderer,
            "model": {"path": self.source, "meta": getattr(self.model, "meta", {}) or {}},
            "files": names,
        }
        (out / names["json"]).write_text(json.dumps(record, indent=1, default=str))
        return record


def unique_stems(paths) -> list[str]:
    """File stems of ``paths``, a repeated stem suffixed _1, _2, ... in order."""
    seen: dict[str, int] = {}
    out = []
    for p in paths:
        stem = Path(p).stem
        n = seen.get(stem, 0)
        seen[stem] = n + 1
        out.append(stem if n == 0 else f"{stem}_{n}")
    return out


def predict_files(model_path, images, out, masks=None, boxes=None, config: PredictConfig | None = None) -> list[dict]:
    """Check every input, load the model, predict and write each image's files; returns the JSON records."""
    inputs = read_inputs(images, masks, boxes)
    config = config or PredictConfig()
    predictor = Predictor(load_predictor_model(model_path, config.device), config, source=str(model_path))
    return [predictor.write(predictor.predict(inp), out, stem)
            for inp, stem in zip(inputs, unique_stems(i.path for i in inputs))]  # fmt: skip


# ------------------------------------------------------------------------------ command line


def _box_arg(text: str):
    try:
        return parse_box(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_predict_command(sub) -> argparse.ArgumentParser:
    """Register ``predict`` on the ``vmr`` command's subparsers."""
    sp = sub.add_parser("predict", help="reconstruct meshes, textures and cameras from images with a trained model")
    which = sp.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", default=None, help="model file or training checkpoint")
    which.add_argument("--category", choices=CATEGORIES, default=None, help="use the shipped models/{category}.pt")
    sp.add_argument("images", nargs="+", metavar="IMAGE", help="input image files (any size)")
    sp.add_argument("--mask", nargs="+", default=None, metavar="M",
                    help="one mask per image, in order, after the images: crop around each")  # fmt: skip
    sp.add_argument("--box", type=_box_arg, action="append", default=None, metavar="x0,y0,x1,y1",
                    help="the object's tight box in pixels (once for all images, or once per image)")  # fmt: skip
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument("--camera-hypotheses", type=int, default=1, metavar="N",
                    help="try the predicted camera turned by N azimuths about the mesh's up axis and keep the best "
                         "fit to the mask (needs --mask; default 1: the camera as predicted)")  # fmt: skip
    sp.add_argument("--renderer", default="auto", help="renderer backend (default auto: the fastest available)")
    sp.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    sp.add_argument("--image-size", type=int, default=None,
                    help=f"model input size S (default: the model's, else {DEFAULT_IMAGE_SIZE})")  # fmt: skip
    sp.set_defaults(func=cmd_predict)
    return sp


def cmd_predict(args) -> int:
    """Bad input raises ValueError / FileNotFoundError with a one-line message (``vmr.cli.main``
    prints it as ``vmr predict: error: ...`` and exits 2)."""
    path = resolve_model_path(args.checkpoint, args.category)
    config = PredictConfig(image_size=args.image_size, renderer=args.renderer, device=args.device,
                           camera_hypotheses=args.camera_hypotheses)
    records = predict_files(path, args.images, args.out, args.mask, args.box, config)
    for r in records:
        alpha = " (the image's alpha channel)" if r["crop"]["source"] == "alpha" else ""
        iou = "" if r["mask_iou"] is None else f"  mask IoU {r['mask_iou']:.3f}{alpha}"
        print(f"{r['image']}: {', '.join(r['files'][k] for k in ('obj', 'glb', 'overlay', 'side', 'json'))}{iou}")
    print(f"wrote {len(records)} reconstruction(s) to {args.out}")
    return 0
