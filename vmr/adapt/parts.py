"""Part correspondence (UMR-style): propagated image parts pull the mesh vertices of the same part.

The paper (Li et al. 2020) paints parts with UVC, whose weights cannot be had; here the parts are
N_p equal-area vertical stripes of the mask, propagated through the window by a
:class:`PartPropagator` (dense DIS optical flow, or ground-truth tracks for ablation).

Per window (:meth:`PartCorrespondence.prepare_window`, recomputed at each window start):

1. Painting: the window's middle frame (the nearest one whose mask is not withheld) gets
   :func:`stripe_parts` of its mask.
2. Propagation (:func:`propagate_parts`): backward to the window's first frame and forward to its
   last, one known frame at a time; after each warp the labels are intersected with that frame's
   mask and the unlabelled mask pixels take the nearest label (:func:`fill_parts`). Frames whose
   masks are withheld are skipped: they are never painted, get no parts, and the chain steps over
   them (the flow is computed directly between the known frames on either side).
3. UV parts (:func:`texel_votes`, :func:`vertex_parts`): each known frame's predicted texels
   (``Reconstruction.texels``, grid units of the crop) that the z-buffer sees vote for the part at
   the crop pixel they sample; votes are summed over the window's frames. Vertex rule: a vertex
   sums the votes of the texels of its incident faces, each weighted by the texel's barycentric
   weight of that vertex (``renderers.textures.texel_barycentrics``), and takes the part with the
   most votes; a vertex with no vote is left out of every part.
4. Loss (:meth:`PartCorrespondence.loss`): per frame and part, the squared one-sided Chamfer
   distance from the projected part vertices (predicted camera, NDC) to points sampled from the
   propagated part (its pixel centres in NDC), summed over the part's vertices and divided by its
   vertex count (UMR); the mean over the (frame, part) pairs that have both vertices and pixels.

Pixel conventions are :mod:`renderers.sampling`'s (column c's centre at u = c, row r's at v = r).
All images of a window are the S x S crops the model sees, so part maps live in crop pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

import renderers
from renderers.sampling import pixel_to_ndc
from renderers.textures import texel_barycentrics

NO_PART = -1  # label of pixels / vertices outside every part


# ---------------------------------------------------------------------------------------- checks


def _check_mask(mask, name: str) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"{name}: expected an (H, W) mask, got shape {m.shape}")
    return m.astype(bool) if m.dtype == bool else m > (127 if m.dtype == np.uint8 else 0.5)


def _check_labels(labels, name: str) -> np.ndarray:
    lab = np.asarray(labels)
    if lab.ndim != 2 or not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"{name}: expected an (H, W) integer label map, got shape {lab.shape} dtype {lab.dtype}")
    return lab


def _check_num_parts(num_parts) -> int:
    if isinstance(num_parts, bool) or not isinstance(num_parts, int) or num_parts < 1:
        raise ValueError(f"num_parts={num_parts!r}: expected a positive int")
    return num_parts


# ---------------------------------------------------------------------------------------- painting


def stripe_parts(mask: np.ndarray, num_parts: int = 6) -> np.ndarray:
    """Equal-area vertical stripes of a mask.

    Args:
        mask: (H, W) bool (or uint8 > 127, float > 0.5).
        num_parts: N_p.

    Returns:
        (H, W) int16, ``NO_PART`` outside the mask. Concretely, a whole column c of mask pixels takes
        part ``floor(N_p * m_c / n)`` (clipped to N_p - 1), where n is the mask's pixel count and m_c
        the count of mask pixels left of column c's middle (the columns before it plus half of its
        own): the x quantiles of the mask's pixels, so each part's area is n / N_p to within the
        largest column count.
    """
    m = _check_mask(mask, "mask")
    k = _check_num_parts(num_parts)
    cols = m.sum(0).astype(np.float64)  # (W,)
    n = cols.sum()
    out = np.full(m.shape, NO_PART, dtype=np.int16)
    if n == 0:
        return out
    middle = np.cumsum(cols) - cols / 2
    part_of_col = np.clip(np.floor(k * middle / n), 0, k - 1).astype(np.int16)
    out[m] = np.broadcast_to(part_of_col[None], m.shape)[m]
    return out


def fill_parts(labels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Intersect a warped label map with a mask and give every unlabelled mask pixel the nearest label.

    Args:
        labels: (H, W) int, ``NO_PART`` (any negative) where unlabelled.
        mask: (H, W) bool.

    Returns:
        (H, W) int16. Concretely, ``out[p] = NO_PART`` outside the mask; inside it ``out[p] = labels[q]``
        for the labelled mask pixel q nearest to p (Euclidean, ``scipy.ndimage.distance_transform_edt``;
        q = p where p is labelled). A mask with no labelled pixel gives ``NO_PART`` everywhere.
    """
    lab = _check_labels(labels, "labels")
    m = _check_mask(mask, "mask")
    if lab.shape != m.shape:
        raise ValueError(f"labels of shape {lab.shape} and mask of shape {m.shape} differ")
    known = m & (lab >= 0)
    out = np.full(m.shape, NO_PART, dtype=np.int16)
    if not known.any():
        return out
    # edt's zeros are the labelled pixels: ``idx`` holds, for every pixel, the nearest labelled one
    _, idx = ndimage.distance_transform_edt(~known, return_indices=True)
    nearest = lab[idx[0], idx[1]]
    out[m] = nearest[m]
    return out


# ---------------------------------------------------------------------------------------- propagators


@runtime_checkable
class PartPropagator(Protocol):
    """Moves a label map from one frame of a video to another.

    ``chained``: True when warps are only good between neighbouring frames (flow): the driver
    then steps frame by frame from the painting frame; False (ground-truth tracks) warps from the
    painting frame straight to each frame.

    ``warp(src_image, dst_image, src_id, dst_id, labels)``: images (H, W, 3) uint8 (or floats in
    [0, 1]) of frames ``src_id`` and ``dst_id`` (video frame indices), labels (H, W) int of frame
    src (``NO_PART`` unlabelled) -> (H, W) int labels of frame dst (``NO_PART`` where nothing
    arrives; mask intersection and filling are the driver's).
    """

    chained: bool

    def warp(self, src_image: np.ndarray, dst_image: np.ndarray, src_id: int, dst_id: int,
             labels: np.ndarray) -> np.ndarray: ...  # fmt: skip


def _gray(image: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        if img.dtype != np.uint8:
            img = np.clip(np.rint(img.astype(np.float64) * 255), 0, 255).astype(np.uint8)
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return img if img.dtype == np.uint8 else np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    raise ValueError(f"{name}: expected an (H, W, 3) or (H, W) image, got shape {img.shape}")


def _pull_labels(labels: np.ndarray, x: np.ndarray, y: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """labels (H, W); x, y (H, W) source pixel coordinates; ok (H, W) -> labels at the nearest source pixel."""
    h, w = labels.shape
    xi, yi = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    ok = ok & (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    out = np.full(labels.shape, NO_PART, dtype=np.int16)
    out[ok] = labels[yi[ok], xi[ok]]
    return out


@dataclass(frozen=True)
class FlowSettings:
    """DIS optical flow and its forward-backward check.

    preset: "ultrafast" | "fast" | "medium" (``cv2.DISOPTICAL_FLOW_PRESET_*``). A destination
    pixel p with backward flow b(p) (to the source) and forward flow f at q = p + b(p) is kept when
    ``|b(p) + f(q)| <= fb_tolerance + fb_relative * (|b(p)| + |f(q)|)`` pixels.
    """

    preset: str = "medium"
    fb_tolerance: float = 1.0
    fb_relative: float = 0.05

    def __post_init__(self):
        if self.preset not in _DIS_PRESETS:
            raise ValueError(f"FlowSettings.preset={self.preset!r}: expected one of {sorted(_DIS_PRESETS)}")
        for name in ("fb_tolerance", "fb_relative"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ValueError(f"FlowSettings.{name}={v!r}: expected a number >= 0")


_DIS_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
                "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}  # fmt: skip


class FlowPropagator:
    """:class:`PartPropagator` by dense DIS optical flow (OpenCV), checked forward against backward.

    A destination pixel takes the label of the source pixel nearest to where its backward flow
    points, if that flow passes the forward-backward check (:class:`FlowSettings`); otherwise it is
    left unlabelled (the driver's fill gives it the nearest label inside the mask).
    """

    chained = True

    def __init__(self, settings: FlowSettings = FlowSettings()):
        self.settings = settings
        self._dis = cv2.DISOpticalFlow_create(_DIS_PRESETS[settings.preset])

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Images a, b (H, W[, 3]) -> (H, W, 2) float32 flow (dx, dy) px with ``a(p) ~ b(p + flow(p))``."""
        ga, gb = _gray(a, "a"), _gray(b, "b")
        if ga.shape != gb.shape:
            raise ValueError(f"images of shapes {ga.shape} and {gb.shape} differ in size")
        return self._dis.calc(ga, gb, None)

    def warp(self, src_image, dst_image, src_id, dst_id, labels):
        lab = _check_labels(labels, "labels")
        back = self.flow(dst_image, src_image)  # dst pixel p lies at p + back(p) in src
        fwd = self.flow(src_image, dst_image)
        h, w = lab.shape
        if back.shape[:2] != (h, w):
            raise ValueError(f"labels of shape {lab.shape} but images of shape {back.shape[:2]}")
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        sx, sy = gx + back[..., 0], gy + back[..., 1]
        f_at = cv2.remap(fwd, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
        err = np.linalg.norm(back + f_at, axis=-1)
        s = self.settings
        bound = s.fb_tolerance + s.fb_relative * (np.linalg.norm(back, axis=-1) + np.linalg.norm(f_at, axis=-1))
        return _pull_labels(lab, sx, sy, np.isfinite(err) & (err <= bound))


class TrackPropagator:
    """:class:`PartPropagator` from ground-truth tracks (the oracle, for ablation).

    Args:
        points: (N, P, 2) positions of P tracked points (e.g. the GT mesh's vertices projected by
            the GT cameras) in crop pixels (u right, v down) of each of the video's N frames.
        visible: (N, P) bool, whether point p is seen in frame n.

    Warps straight from any frame to any other (``chained = False``): every point visible in both
    frames carries the label of the source pixel nearest to it to the destination pixel nearest to
    it (sparse; the driver's fill spreads them over the mask).
    """

    chained = False

    def __init__(self, points, visible):
        pts = np.asarray(points, dtype=np.float64)
        vis = np.asarray(visible)
        if pts.ndim != 3 or pts.shape[2] != 2:
            raise ValueError(f"points: expected shape (N, P, 2), got {pts.shape}")
        if vis.shape != pts.shape[:2]:
            raise ValueError(f"visible: expected shape {pts.shape[:2]} (N, P), got {vis.shape}")
        if not np.isfinite(pts[vis.astype(bool)]).all():
            raise ValueError("points: visible points must be finite")
        self.points, self.visible = pts, vis.astype(bool)

    def warp(self, src_image, dst_image, src_id, dst_id, labels):
        lab = _check_labels(labels, "labels")
        n = self.points.shape[0]
        for name, i in (("src_id", src_id), ("dst_id", dst_id)):
            if not 0 <= int(i) < n:
                raise ValueError(f"{name}={i}: the tracks cover frames 0..{n - 1}")
        h, w = lab.shape
        both = self.visible[src_id] & self.visible[dst_id]
        src = np.rint(self.points[src_id][both]).astype(np.int64)
        dst = np.rint(self.points[dst_id][both]).astype(np.int64)
        inside = ((src >= 0) & (src < (w, h)) & (dst >= 0) & (dst < (w, h))).all(1)
        src, dst = src[inside], dst[inside]
        carried = lab[src[:, 1], src[:, 0]]
        keep = carried >= 0
        out = np.full(lab.shape, NO_PART, dtype=np.int16)
        out[dst[keep, 1], dst[keep, 0]] = carried[keep]
        return out


# ---------------------------------------------------------------------------------------- propagation


def painting_position(num_frames: int, known: Sequence[bool]) -> int:
    """The window position that is painted: the middle one (``num_frames // 2``) or, when its mask is
    withheld, the nearest known one (the earlier on a tie). ValueError when no mask is known."""
    idx = np.flatnonzero(np.asarray(known, dtype=bool))
    if idx.size == 0:
        raise ValueError("every mask of the window is withheld: nothing to paint parts on")
    mid = num_frames // 2
    return int(idx[np.argmin(np.abs(idx - mid) * 2 + (idx > mid))])


def propagate_parts(propagator: PartPropagator, frames: np.ndarray, masks: np.ndarray, frame_ids: Sequence[int],
                    withheld: Iterable[int] = (), num_parts: int = 6) -> np.ndarray:  # fmt: skip
    """Paint stripes on the window's middle frame and carry them to its first and last frame.

    Args:
        propagator: a :class:`PartPropagator`.
        frames: (N, H, W, 3) the window's crops (uint8, or floats in [0, 1]).
        masks: (N, H, W) bool; the entries of withheld frames are never read.
        frame_ids: N video frame indices of the window's frames (what the propagator and
            ``withheld`` are indexed by).
        withheld: video frame indices whose masks are withheld.
        num_parts: N_p.

    Returns:
        (N, H, W) int16 part maps, ``NO_PART`` outside parts and everywhere on withheld frames.
        Concretely, ``out[paint] = stripe_parts(masks[paint])``; stepping away from the painting
        position over known frames only, ``out[j] = fill_parts(propagator.warp(.., labels_src), masks[j])``
        where the source is the previous known frame that has labels (chained propagators) or
        the painting frame (unchained).
    """
    frames = np.asarray(frames)
    masks = np.asarray(masks)
    n = len(frame_ids)
    if frames.ndim not in (3, 4) or frames.shape[0] != n:
        raise ValueError(f"frames: expected shape ({n}, H, W, 3) for {n} frame_ids, got {frames.shape}")
    if masks.shape != (n,) + frames.shape[1:3]:
        raise ValueError(f"masks: expected shape {(n,) + frames.shape[1:3]}, got {masks.shape}")
    hidden = {int(i) for i in withheld}
    known = [int(i) not in hidden for i in frame_ids]
    paint = painting_position(n, known)
    out = np.full(masks.shape, NO_PART, dtype=np.int16)
    out[paint] = stripe_parts(masks[paint], num_parts)
    for direction in (range(paint + 1, n), range(paint - 1, -1, -1)):
        src = paint
        for j in direction:
            if not known[j]:
                continue
            warped = propagator.warp(frames[src], frames[j], int(frame_ids[src]), int(frame_ids[j]), out[src])
            out[j] = fill_parts(warped, _check_mask(masks[j], f"masks[{j}]"))
            if propagator.chained and (out[j] >= 0).any():
                src = j
    return out


# ---------------------------------------------------------------------------------------- UV parts


def texel_votes(part_maps: torch.Tensor, texels: torch.Tensor, visible: torch.Tensor, num_parts: int) -> torch.Tensor:
    """Votes of visible texels for the parts they sample.

    Args:
        part_maps: (N, S, S) int part labels of N frames (``NO_PART`` none).
        texels: (N, F, T, 2) grid units of the crop (``Reconstruction.texels``: x right, y down,
            [-1, 1] edge to edge, ``grid_sample``'s align_corners=False).
        visible: (N, F, T) bool z-buffer visibility (``Objective.texel_visibility``).
        num_parts: N_p.

    Returns:
        (F, T, N_p) float32 counts. Concretely, ``out[f, t, k]`` is the number of frames n with
        ``visible[n, f, t]`` whose part map's pixel nearest to ``texels[n, f, t]`` is part k (texels
        outside the crop vote for nothing).
    """
    k = _check_num_parts(num_parts)
    if part_maps.dim() != 3 or texels.dim() != 4 or texels.shape[-1] != 2:
        raise ValueError(f"part_maps (N, S, S) and texels (N, F, T, 2) expected, got {tuple(part_maps.shape)} "
                         f"and {tuple(texels.shape)}")  # fmt: skip
    if visible.shape != texels.shape[:3] or part_maps.shape[0] != texels.shape[0]:
        raise ValueError(f"visible: expected shape {tuple(texels.shape[:3])} and part_maps {texels.shape[0]} frames, "
                         f"got {tuple(visible.shape)} and {part_maps.shape[0]}")  # fmt: skip
    maps = part_maps.to(texels.device).long()
    onehot = (maps[:, None] == torch.arange(k, device=maps.device)[None, :, None, None]).float()  # (N, K, S, S)
    grid = texels.detach().float()
    votes = F.grid_sample(onehot, grid, mode="nearest", padding_mode="zeros", align_corners=False)  # (N, K, F, T)
    votes = votes * visible.to(votes.device)[:, None].float()
    return votes.sum(0).permute(1, 2, 0).contiguous()


def vertex_parts(votes: torch.Tensor, faces: torch.Tensor, num_vertices: int, texels_per_side: int) -> torch.Tensor:
    """Each vertex's part from the texel votes around it.

    Args:
        votes: (F, T, N_p) from :func:`texel_votes`, T = R * R.
        faces: (F, 3) int64.
        num_vertices: V.
        texels_per_side: R.

    Returns:
        (V,) int64, ``NO_PART`` for vertices without a vote. Concretely, with
        ``w = texel_barycentrics(R)`` (T, 3), ``score[v, k] = sum over (f, c) with faces[f, c] = v and
        t of w[t, c] votes[f, t, k]`` and ``out[v] = argmax_k score[v, k]`` (the lowest k on a tie)
        where ``sum_k score[v, k] > 0``.
    """
    r = int(texels_per_side)
    bary = texel_barycentrics(r, torch.float32, votes.device)  # (T, 3)
    f, t, k = votes.shape
    if t != bary.shape[0] or faces.shape != (f, 3):
        raise ValueError(f"votes (F, T, N_p) = {tuple(votes.shape)} need faces ({f}, 3) and T = R^2 = {bary.shape[0]}; "
                         f"got faces {tuple(faces.shape)}")  # fmt: skip
    per_corner = torch.einsum("ftk,tc->fck", votes.float(), bary)  # (F, 3, K)
    score = torch.zeros(num_vertices, k, device=votes.device)
    score.index_add_(0, faces.to(votes.device).reshape(-1), per_corner.reshape(-1, k))
    best = score.argmax(1)
    return torch.where(score.sum(1) > 0, best, torch.full_like(best, NO_PART))


# ---------------------------------------------------------------------------------------- loss


def chamfer_to_points(points: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """One-sided squared Chamfer: points (n, 2), targets (m, 2) -> scalar ``sum_i min_j |p_i - t_j|^2 / n``."""
    return torch.cdist(points, targets.to(points)).pow(2).min(1).values.mean()


@dataclass(frozen=True)
class PartConfig:
    """num_parts: N_p; max_points: points sampled (without replacement) from each part of each frame
    (all of its pixels when fewer); seed: of that sampling (drawn with (seed, frame id, part))."""

    num_parts: int = 6
    max_points: int = 256
    seed: int = 0

    def __post_init__(self):
        _check_num_parts(self.num_parts)
        if isinstance(self.max_points, bool) or not isinstance(self.max_points, int) or self.max_points < 1:
            raise ValueError(f"PartConfig.max_points={self.max_points!r}: expected a positive int")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"PartConfig.seed={self.seed!r}: expected an int >= 0")


TexelSource = Callable[[list[int]], tuple[torch.Tensor, torch.Tensor]]


class PartCorrespondence:
    """The part-correspondence loss of one video, prepared window by window.

    Args:
        faces: (F, 3) int64 template faces (``CategoryModel.faces``).
        num_vertices: V.
        texels_per_side: R (``CategoryModel.texels_per_side``).
        propagator: a :class:`PartPropagator` (default :class:`FlowPropagator`).
        config: :class:`PartConfig`.

    Use: ``pc.prepare_window(frames, masks, frame_ids, texels, visible, withheld)`` at each window
    start, then ``pc.loss(rec.verts, rec.camera, batch_frame_ids)`` at each iteration.
    """

    def __init__(self, faces: torch.Tensor, num_vertices: int, texels_per_side: int,
                 propagator: PartPropagator | None = None, config: PartConfig = PartConfig()):  # fmt: skip
        faces = torch.as_tensor(faces)
        if faces.dim() != 2 or faces.shape[1] != 3 or faces.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"faces: expected an (F, 3) integer tensor, got {tuple(faces.shape)} {faces.dtype}")
        if int(faces.max()) >= num_vertices or int(faces.min()) < 0:
            raise ValueError(f"faces: indices must lie in [0, num_vertices={num_vertices})")
        self.faces = faces.long().cpu()
        self.num_vertices = int(num_vertices)
        self.texels_per_side = int(texels_per_side)
        self.propagator = FlowPropagator() if propagator is None else propagator
        if not isinstance(self.propagator, PartPropagator):
            raise TypeError(f"propagator: expected a PartPropagator (chained, warp), got {type(propagator).__name__}")
        self.config = config
        self.part_maps: np.ndarray | None = None  # (N, S, S) int16 of the prepared window
        self.frame_ids: list[int] = []
        self.vertex_part = torch.full((self.num_vertices,), NO_PART, dtype=torch.long)  # (V,)
        self._part_index: list[torch.Tensor] = []  # per part: (n_k,) vertex indices
        self._targets: dict[int, list[tuple[int, torch.Tensor]]] = {}  # frame id -> [(part, (m, 2) NDC)]
        self._on_device: dict = {}  # (device, dtype) -> (part indices, targets) copies of the two above

    @classmethod
    def for_model(cls, model, propagator: PartPropagator | None = None,
                  config: PartConfig = PartConfig()) -> PartCorrespondence:  # fmt: skip
        """The loss for a :class:`vmr.model.CategoryModel`'s topology and texel table."""
        return cls(model.faces, model.config.num_vertices, model.texels_per_side, propagator, config)

    def prepare_window(self, frames: np.ndarray, masks: np.ndarray, frame_ids: Sequence[int],
                       texels: torch.Tensor | TexelSource, visible: torch.Tensor | None = None,
                       withheld: Iterable[int] = ()) -> dict:  # fmt: skip
        """Propagate parts over one window and map them onto the template.

        Args:
            frames: (N, S, S, 3) the window's crops (uint8 or floats in [0, 1]).
            masks: (N, S, S) bool crop masks (withheld entries are ignored).
            frame_ids: N video frame indices (what :meth:`loss` and ``withheld`` refer to).
            texels: (N, F, T, 2) predicted texels of every window frame (``Reconstruction.texels``),
                with ``visible`` (N, F, T) bool (``Objective.texel_visibility``); or a callable
                ``texels(positions) -> (texels (n, F, T, 2), visible (n, F, T))`` for a list of n
                window positions, called once with the positions that have parts.
            visible: see ``texels`` (None with a callable).
            withheld: video frame indices whose masks are withheld (no parts, no loss target).

        Returns:
            {"paint_frame": video index painted, "frames_with_parts": [video indices],
             "vertices_per_part": [n_k], "unassigned_vertices": int}.
        """
        ids = [int(i) for i in frame_ids]
        hidden = {int(i) for i in withheld}
        maps = propagate_parts(self.propagator, frames, masks, ids, hidden, self.config.num_parts)
        has = [j for j in range(len(ids)) if (maps[j] >= 0).any()]
        if callable(texels):
            if visible is not None:
                raise ValueError("visible: give it only with a texels tensor, not with a callable")
            tex, vis = texels(has) if has else (None, None)
        else:
            n = len(ids)
            if not isinstance(texels, torch.Tensor) or texels.dim() != 4 or texels.shape[0] != n:
                raise ValueError(f"texels: expected an (N={n}, F, T, 2) tensor or a callable")
            if not isinstance(visible, torch.Tensor) or visible.shape != texels.shape[:3]:
                raise ValueError(f"visible: expected a bool tensor of shape {tuple(texels.shape[:3])}")
            tex, vis = texels[has], visible[has]
        k = self.config.num_parts
        if has:
            votes = texel_votes(torch.from_numpy(maps[has]), tex, vis, k)
            self.vertex_part = vertex_parts(votes.cpu(), self.faces, self.num_vertices, self.texels_per_side)
        else:
            self.vertex_part = torch.full((self.num_vertices,), NO_PART, dtype=torch.long)
        self._part_index = [torch.nonzero(self.vertex_part == p).reshape(-1) for p in range(k)]
        self._targets = {ids[j]: self._frame_targets(maps[j], ids[j]) for j in has}
        self.part_maps, self.frame_ids = maps, ids
        self._on_device = {}
        paint = painting_position(len(ids), [i not in hidden for i in ids])
        return {"paint_frame": ids[paint], "frames_with_parts": [ids[j] for j in has],
                "vertices_per_part": [int(i.numel()) for i in self._part_index],
                "unassigned_vertices": int((self.vertex_part < 0).sum())}  # fmt: skip

    def _frame_targets(self, part_map: np.ndarray, frame_id: int) -> list[tuple[int, torch.Tensor]]:
        """(S, S) part map -> [(part, (m, 2) float32 NDC pixel centres)] for parts with vertices and pixels."""
        out = []
        for p, index in enumerate(self._part_index):
            rows, cols = np.nonzero(part_map == p)
            if index.numel() == 0 or rows.size == 0:
                continue
            if rows.size > self.config.max_points:
                rng = np.random.default_rng((self.config.seed, frame_id, p))
                pick = np.sort(rng.choice(rows.size, self.config.max_points, replace=False))
                rows, cols = rows[pick], cols[pick]
            uv = torch.from_numpy(np.stack((cols, rows), 1).astype(np.float32))
            out.append((p, pixel_to_ndc(uv, tuple(part_map.shape))))
        return out

    def loss(self, verts: torch.Tensor, camera, frame_ids: Sequence[int]) -> torch.Tensor:
        """Part-correspondence loss of a batch.

        Args:
            verts: (B, V, 3) predicted meshes; camera: their camera (batch B, e.g. the predicted
                ``WeakPerspectiveCamera``); frame_ids: B video frame indices of the batch.

        Returns:
            Scalar, differentiable w.r.t. verts and camera. Concretely, the mean over the pairs
            (b, k) where frame ``frame_ids[b]`` has part k's pixels and part k has vertices of
            :func:`chamfer_to_points` (all of part k's projected vertices, seen or occluded in that
            frame, to the sampled part points; UMR's rule); 0 (still
            attached to the graph) when there is no pair, e.g. every frame withheld.
        """
        if self.part_maps is None:
            raise RuntimeError("PartCorrespondence.loss: call prepare_window first")
        if verts.dim() != 3 or verts.shape[1:] != (self.num_vertices, 3):
            raise ValueError(f"verts: expected shape (B, {self.num_vertices}, 3), got {tuple(verts.shape)}")
        ids = [int(i) for i in frame_ids]
        if len(ids) != verts.shape[0]:
            raise ValueError(f"frame_ids: {len(ids)} given for a batch of {verts.shape[0]}")
        proj = camera.transform(verts)[..., :2]  # (B, V, 2) NDC
        if proj.shape[0] != len(ids):
            raise ValueError(f"camera: batch {len(camera)} does not match verts' {verts.shape[0]}")
        key = (proj.device, proj.dtype)
        if key not in self._on_device:
            self._on_device[key] = ([i.to(proj.device) for i in self._part_index],
                                    {f: [(p, x.to(proj)) for p, x in t] for f, t in self._targets.items()})  # fmt: skip
        index, targets = self._on_device[key]
        terms = [chamfer_to_points(proj[b, index[p]], pts) for b, i in enumerate(ids) for p, pts in targets.get(i, ())]
        if not terms:
            return proj.sum() * 0.0
        return torch.stack(terms).mean()


@torch.no_grad()
def predicted_texels(model, objective, images: torch.Tensor, batch_size: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """Texels and their visibility for a window's frames, as :meth:`PartCorrespondence.prepare_window` takes them.

    Args: model: a :class:`vmr.model.CategoryModel`; objective: its :class:`vmr.model.objective.Objective`;
    images: (n, 3, S, S) crops in [0, 1]; batch_size: frames per forward pass.

    Returns: texels (n, F, T, 2) ``Reconstruction.texels`` and visible (n, F, T) bool
    (``Objective.texel_visibility``), on the images' device. The model's train/eval mode is left as it is.
    """
    tex, vis = [], []
    for start in range(0, images.shape[0], int(batch_size)):
        rec = model(images[start:start + int(batch_size)])
        tex.append(rec.texels)
        vis.append(objective.texel_visibility(model, rec))
    return torch.cat(tex), torch.cat(vis)


@torch.no_grad()
def vertex_tracks(verts: torch.Tensor, faces: torch.Tensor, camera, image_size: int, renderer: str = "torch",
                  depth_tolerance: float = 0.02) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Ground-truth tracks for :class:`TrackPropagator`: a mesh sequence's vertices seen by its cameras.

    Args:
        verts: (N, V, 3) meshes of one topology (e.g. ``RenderedVideo.meshes()``); faces: (F, 3) int64.
        camera: any ``renderers.cameras.Camera`` of batch N mapping them into the S x S crops (e.g. a
            ``PerspectiveCamera`` from the frames' ``gt_K`` (of the crop), ``gt_R``, ``gt_t``).
        image_size: S. renderer: the backend of the z-buffer.
        depth_tolerance: fraction of each mesh's depth extent by which a vertex may lie behind the
            z-buffer's depth at its pixel and still count as seen.

    Returns:
        points (N, V, 2) float64 crop pixels (u right, v down) and visible (N, V) bool. Concretely,
        vertex v of frame n is visible when its pixel ``ndc_to_pixel(camera.transform(verts))`` rounds
        to a pixel of the image covered by the z-buffer and its depth is at most that pixel's depth
        plus ``depth_tolerance`` times the frame's vertex depth range.
    """
    settings = renderers.RasterSettings(image_size=int(image_size), double_sided=True)
    depth, face = renderers.MeshRenderer(settings, renderer=renderer).zbuffer(verts, faces.long(), camera)
    proj = camera.transform(verts)  # (N, V, 3) NDC x, y, depth
    pix = renderers.sampling.ndc_to_pixel(proj[..., :2], int(image_size))
    cell = pix.round().long()
    s = int(image_size)
    inside = ((cell >= 0) & (cell < s)).all(-1)
    flat = cell[..., 1].clamp(0, s - 1) * s + cell[..., 0].clamp(0, s - 1)
    there = depth.reshape(depth.shape[0], -1).gather(1, flat)
    covered = face.reshape(face.shape[0], -1).gather(1, flat) >= 0
    z = proj[..., 2]
    slack = depth_tolerance * (z.max(1, keepdim=True).values - z.min(1, keepdim=True).values)
    visible = inside & covered & (z <= there + slack)
    return pix.double().cpu().numpy(), visible.cpu().numpy()
