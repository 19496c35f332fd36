"""Photographic backgrounds for rendered samples.

Sources (all return float32 RGB in [0, 1] of the asked size, drawn with a caller's
``numpy.random.Generator`` so that a seed fixes every choice):

- :class:`DavisRegions`: random square regions of DAVIS frames that avoid the masked animal
  (mask dilated by ``margin`` pixels); a region is accepted only if it contains no dilated-mask
  pixel. When no free region of at least ``min_side`` exists in a frame after ``tries``
  attempts, another frame is tried; frames that are mostly animal fall back to inpainting. A
  frame whose shorter side is below ``min_side`` offers squares of its shorter side only.
- :class:`DavisInpainted`: a DAVIS frame with the animal removed by ``cv2.inpaint`` (Telea) over
  the dilated mask, then a random square region of it.
- :class:`ImageFolder`: user-supplied images (jpg/png), random square regions.
- :class:`Solid`: a random smooth gradient (no data needed; the fallback in tests).
- :class:`Natural`: procedural 1/f textures at low saturation, horizons, bars and motion blur (the
  statistics of outdoor photographs), no data needed.
- :class:`Clutter`: procedural clutter (multi-scale colour noise under random shapes and strokes),
  no data needed: textured backgrounds for models that will be scored on real video whose frames
  must not appear in training.

:func:`make_background_source` builds one from a short spec string
("davis", "davis-inpaint", "mixed", "solid", "clutter", "synthetic", "natural", "procedural", or a folder path).

DAVIS frames that show an animal outside the mask are left out (:data:`UNANNOTATED_FROM`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from vmr.data.data_root import resolve_data_root
from vmr.data.imageio import IMAGE_EXTS, list_images, read_mask, read_rgb

#: DAVIS sequences whose later frames show a second, unannotated animal (a white camel walks in
#: behind the masked one from about frame 15): frames from this index on are not used as backgrounds.
UNANNOTATED_FROM = {"camel": 15}


def _resize_square(region: np.ndarray, size: int) -> np.ndarray:
    interp = cv2.INTER_AREA if region.shape[0] > size else cv2.INTER_LINEAR
    return cv2.resize(region, (size, size), interpolation=interp).astype(np.float32) / 255.0


def _random_square(img: np.ndarray, rng: np.random.Generator, size: int, min_frac: float = 0.35) -> np.ndarray:
    h, w = img.shape[:2]
    side = int(rng.uniform(min_frac, 1.0) * min(h, w))
    side = max(side, 1)
    y = int(rng.integers(0, h - side + 1))
    x = int(rng.integers(0, w - side + 1))
    out = img[y : y + side, x : x + side]
    if rng.random() < 0.5:
        out = out[:, ::-1]
    return _resize_square(np.ascontiguousarray(out), size)


def davis_sequences(data_root=None) -> list[tuple[Path, Path]]:
    """[(frames dir, masks dir)] of every DAVIS 480p sequence under ``<data root>/davis2016``.

    The data root is resolved by :func:`vmr.data.data_root.resolve_data_root` (FileNotFoundError
    naming ``--data-root`` and ``VMR_DATA`` when it is missing); an empty list when it has no DAVIS.
    """
    base = resolve_data_root(data_root) / "davis2016"
    seqs = []
    for d in sorted((base / "JPEGImages" / "480p").glob("*")):
        m = base / "Annotations" / "480p" / d.name
        if d.is_dir() and m.is_dir():
            seqs.append((d, m))
    return seqs


@lru_cache(maxsize=256)
def _davis_frame(frame_path: str, mask_path: str, margin: int):
    img = read_rgb(frame_path)
    mask = read_mask(mask_path)
    k = 2 * margin + 1
    dil = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    return img, dil


class BackgroundSource:
    """Draws (size, size, 3) float32 RGB backgrounds with a caller's generator."""

    name = "base"

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        raise NotImplementedError


class Solid(BackgroundSource):
    """A random two-colour vertical/horizontal gradient with mild noise."""

    name = "solid"

    def sample(self, rng, size):
        c0, c1 = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
        a = np.linspace(0, 1, size, dtype=np.float32)
        grad = a[:, None] if rng.random() < 0.5 else a[None, :]
        img = c0 + (c1 - c0) * np.broadcast_to(grad, (size, size))[..., None]
        img = img + rng.normal(0, 0.01, img.shape)
        return np.clip(img, 0, 1).astype(np.float32)


class Clutter(BackgroundSource):
    """Procedural clutter: a multi-scale colour-noise field under random ellipses, boxes and strokes.

    Concretely, the field is the sum of ``octaves`` bicubically upsampled uniform-noise grids
    (cells of side/2**(o+1), amplitude 0.5**o), its three channels mixed by a random 3x3 colour
    matrix around a random mean colour; then ``shapes`` filled shapes and strokes of random
    colours and sizes (2-40 % of the side) are drawn on it, a Gaussian blur of sigma in [0, 1.5] px
    softens it and a random saturation in [0.3, 1] tones it down. Values are clipped to [0, 1].
    Every draw comes from ``rng``.
    """

    name = "clutter"

    def __init__(self, octaves: int = 4, shapes: tuple[int, int] = (4, 24)):
        if int(octaves) < 1:
            raise ValueError(f"octaves={octaves!r}: expected >= 1")
        if not (0 <= shapes[0] <= shapes[1]):
            raise ValueError(f"shapes={shapes!r}: expected (low, high) with 0 <= low <= high")
        self.octaves, self.shapes = int(octaves), (int(shapes[0]), int(shapes[1]))

    def sample(self, rng, size):
        field = np.zeros((size, size, 3), np.float32)
        for o in range(self.octaves):
            cells = max(2, min(size, 2 ** (o + 1)))
            grid = rng.uniform(-1, 1, (cells, cells, 3)).astype(np.float32)
            field += 0.5**o * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        mix = rng.normal(0, 0.25, (3, 3)).astype(np.float32) + np.eye(3, dtype=np.float32) * rng.uniform(0, 0.2)
        img = rng.uniform(0.2, 0.8, 3).astype(np.float32) + field @ mix.T
        img = np.ascontiguousarray(np.clip(img, 0, 1))
        for _ in range(int(rng.integers(self.shapes[0], self.shapes[1] + 1))):
            colour = tuple(float(c) for c in rng.uniform(0, 1, 3))
            cx, cy = (int(v) for v in rng.integers(0, size, 2))
            a, b = (max(1, int(size * rng.uniform(0.02, 0.4))) for _ in range(2))
            kind = rng.integers(3)
            if kind == 0:
                cv2.ellipse(img, (cx, cy), (a, b), float(rng.uniform(0, 180)), 0, 360, colour, -1, cv2.LINE_AA)
            elif kind == 1:
                cv2.rectangle(img, (cx - a, cy - b), (cx + a, cy + b), colour, -1, cv2.LINE_AA)
            else:
                x2, y2 = (int(v) for v in rng.integers(0, size, 2))
                cv2.line(img, (cx, cy), (x2, y2), colour, max(1, int(size * rng.uniform(0.005, 0.04))), cv2.LINE_AA)
        sigma = float(rng.uniform(0, 1.5))
        if sigma > 0.3:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        grey = img.mean(axis=2, keepdims=True)
        img = grey + rng.uniform(0.3, 1.0) * (img - grey)  # photographs are rarely fully saturated
        return np.clip(img, 0, 1).astype(np.float32)


def _pink_field(rng, size: int, beta: float, stretch: float, angle: float) -> np.ndarray:
    """(size, size) float32 noise with amplitude spectrum 1 / f**beta, zero mean, unit std.

    Concretely, white complex noise W(fx, fy) is scaled by 1 / max(f, 1 / size)**beta with
    f = |(fx, fy)| measured after the frequency axes are rotated by ``angle`` and the first one is
    multiplied by ``stretch`` (stretch > 1 smears the texture along the direction ``angle`` +
    90 deg, like grass, sand ripples or motion blur); out = Re(IFFT), standardised.
    """
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    c, s = np.cos(angle), np.sin(angle)
    u, v = (c * fx + s * fy) * stretch, -s * fx + c * fy
    f = np.maximum(np.hypot(u, v), 1.0 / size)
    spec = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) / f**beta
    spec[0, 0] = 0.0
    out = np.fft.ifft2(spec).real
    return ((out - out.mean()) / (out.std() + 1e-12)).astype(np.float32)


def _natural_colour(rng) -> np.ndarray:
    """(3,) RGB in [0, 1] of a random hue at low saturation (most of a photograph's pixels are
    within about 0.4 of grey), value in [0.2, 0.95]."""
    hsv = np.array([[[rng.uniform(0, 360), rng.beta(1.5, 4.0), rng.uniform(0.2, 0.95)]]], np.float32)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]


class Natural(BackgroundSource):
    """Procedural textures with the statistics of outdoor photographs, no data needed.

    Concretely: one or two regions (a random, slightly tilted horizon splits the frame with
    probability ``horizon_p``), each filled with a 1/f**beta noise texture (beta in [0.8, 1.6],
    anisotropic with probability 0.5: :func:`_pink_field`) mapped onto a ramp between two
    low-saturation colours (:func:`_natural_colour`) with a small independent chroma noise; thin
    light bars (poles, rails, fences) with probability ``bars_p``; then a motion blur along a random
    direction (length up to 12 % of the side) with probability ``motion_p`` or a Gaussian blur of
    sigma in [0, 1.2] px, and sensor noise of std 0.01. Values are clipped to [0, 1]; every draw
    comes from ``rng``.
    """

    name = "natural"

    def __init__(self, horizon_p: float = 0.5, bars_p: float = 0.3, motion_p: float = 0.5):
        for k, v in (("horizon_p", horizon_p), ("bars_p", bars_p), ("motion_p", motion_p)):
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{k}={v!r}: expected a probability in [0, 1]")
        self.horizon_p, self.bars_p, self.motion_p = float(horizon_p), float(bars_p), float(motion_p)

    def _region(self, rng, size: int) -> np.ndarray:
        aniso = rng.random() < 0.5
        field = _pink_field(rng, size, rng.uniform(0.8, 1.6), rng.uniform(1.5, 5.0) if aniso else 1.0,
                            rng.uniform(0, np.pi))  # fmt: skip
        t = np.clip(0.5 + rng.uniform(0.15, 0.35) * field, 0, 1)[..., None]
        c0, c1 = _natural_colour(rng), _natural_colour(rng)
        chroma = rng.uniform(0, 0.025) * np.stack([_pink_field(rng, size, 1.2, 1.0, 0.0) for _ in range(3)], -1)
        return c0 + (c1 - c0) * t + chroma

    def sample(self, rng, size):
        img = self._region(rng, size)
        if rng.random() < self.horizon_p:
            other = self._region(rng, size)
            y = np.arange(size, dtype=np.float32)[:, None] / size
            x = np.arange(size, dtype=np.float32)[None, :] / size
            edge = rng.uniform(0.1, 0.7) + np.tan(np.radians(rng.uniform(-15, 15))) * (x - 0.5)
            img = np.where((y < edge)[..., None], other, img)
        img = np.ascontiguousarray(np.clip(img, 0, 1).astype(np.float32))
        if rng.random() < self.bars_p:
            for _ in range(int(rng.integers(1, 6))):
                colour = tuple(float(c) for c in rng.uniform(0.6, 1.0) * (0.8 + 0.2 * rng.random(3)))
                p0 = rng.uniform(-0.2, 1.2, 2) * size
                ang = rng.uniform(0, np.pi)
                p1 = p0 + 2 * size * np.array([np.cos(ang), np.sin(ang)])
                width = max(1, int(size * rng.uniform(0.01, 0.05)))
                cv2.line(img, tuple(int(v) for v in p0), tuple(int(v) for v in p1), colour, width, cv2.LINE_AA)
        if rng.random() < self.motion_p:
            n = max(2, int(size * rng.uniform(0.02, 0.12)))
            kernel = np.zeros((n, n), np.float32)
            kernel[n // 2, :] = 1.0 / n
            rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), float(rng.uniform(0, 180)), 1.0)
            kernel = cv2.warpAffine(kernel, rot, (n, n))
            img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6), borderType=cv2.BORDER_REFLECT)
        else:
            sigma = float(rng.uniform(0, 1.2))
            if sigma > 0.3:
                img = cv2.GaussianBlur(img, (0, 0), sigma)
        img = img + rng.normal(0, 0.01, img.shape)
        return np.clip(img, 0, 1).astype(np.float32)


class _DavisBase(BackgroundSource):
    def __init__(self, data_root=None, sequences: list[str] | None = None, margin: int = 15, frames=None):
        self.margin = int(margin)
        if frames is not None:  # share another source's frame list
            self.frames = list(frames)
            return
        seqs = davis_sequences(data_root)
        if sequences is not None:
            seqs = [s for s in seqs if s[0].name in set(sequences)]
        self.frames = []
        for fdir, mdir in seqs:
            stop = UNANNOTATED_FROM.get(fdir.name)
            for k, f in enumerate(list_images(fdir)):
                m = mdir / (f.stem + ".png")
                if stop is not None and k >= stop:
                    break
                if m.exists():
                    self.frames.append((str(f), str(m)))
        if not self.frames:
            root = resolve_data_root(data_root)
            raise FileNotFoundError(f"no DAVIS frames with masks under {root}/davis2016 (JPEGImages/480p/SEQ, "
                                    "Annotations/480p/SEQ); pass --data-root or set VMR_DATA to a folder with "
                                    "them, or use --background solid")  # fmt: skip

    def _frame(self, rng):
        f, m = self.frames[int(rng.integers(len(self.frames)))]
        return _davis_frame(f, m, self.margin)


class DavisInpainted(_DavisBase):
    """DAVIS frames with the animal inpainted away (cv2.inpaint, Telea), random square regions."""

    name = "davis-inpaint"

    def __init__(self, *a, radius: int = 9, **k):
        super().__init__(*a, **k)
        self.radius = radius
        self._cache: dict[int, np.ndarray] = {}

    def inpainted(self, index: int) -> np.ndarray:
        """(H, W, 3) uint8 frame ``index`` with its dilated mask inpainted."""
        if index not in self._cache:
            f, m = self.frames[index]
            img, dil = _davis_frame(f, m, self.margin)
            # inpaint at half resolution (the result is smooth anyway; a frame of 1 px side, which
            # would halve to nothing, at full), then paste back at full size
            small = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) if min(img.shape[:2]) > 1 else img
            msmall = cv2.resize(dil.astype(np.uint8), (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
            fill = cv2.inpaint(small, msmall * 255, self.radius, cv2.INPAINT_TELEA)
            fill = cv2.resize(fill, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_LINEAR)
            out = img.copy()
            out[dil] = fill[dil]
            if len(self._cache) > 64:
                self._cache.pop(next(iter(self._cache)))
            self._cache[index] = out
        return self._cache[index]

    def sample(self, rng, size):
        i = int(rng.integers(len(self.frames)))
        return _random_square(self.inpainted(i), rng, size, 0.5)


class DavisRegions(_DavisBase):
    """Random square regions of DAVIS frames that contain no (dilated) animal pixel."""

    name = "davis"

    def __init__(self, *a, min_side: int = 96, tries: int = 40, **k):
        if int(min_side) < 1:
            raise ValueError(f"min_side={min_side!r}: expected a positive number of pixels")
        super().__init__(*a, **k)
        self.min_side = int(min_side)
        self.tries = int(tries)
        self._fallback: DavisInpainted | None = None

    def free_region(self, rng, img, dil):
        """(y, x, side) of a square free of ``dil`` (H, W) or None.

        Sides are drawn in [lo, short) (just ``short`` when lo = short), short = min(H, W) and
        lo = min(min_side, short): a frame shorter than ``min_side`` offers squares of its
        shorter side only, and every square lies inside the frame.
        """
        h, w = dil.shape
        short = min(h, w)
        lo = min(self.min_side, short)
        integ = cv2.integral(dil.astype(np.uint8))
        for _ in range(self.tries):
            side = int(rng.uniform(lo, short))
            y = int(rng.integers(0, h - side + 1))
            x = int(rng.integers(0, w - side + 1))
            s = integ[y + side, x + side] - integ[y, x + side] - integ[y + side, x] + integ[y, x]
            if s == 0:
                return y, x, side
        return None

    def sample(self, rng, size):
        for _ in range(5):
            img, dil = self._frame(rng)
            r = self.free_region(rng, img, dil)
            if r is not None:
                y, x, side = r
                reg = img[y : y + side, x : x + side]
                if rng.random() < 0.5:
                    reg = reg[:, ::-1]
                return _resize_square(np.ascontiguousarray(reg), size)
        if self._fallback is None:
            self._fallback = DavisInpainted(margin=self.margin, frames=self.frames)
        return self._fallback.sample(rng, size)


class ImageFolder(BackgroundSource):
    """Random square regions of user images (a folder, searched recursively, or a list of files)."""

    name = "images"

    def __init__(self, paths):
        if isinstance(paths, (str, Path)) and Path(paths).is_dir():
            files = sorted(p for p in Path(paths).rglob("*") if p.suffix.lower() in IMAGE_EXTS)
        elif isinstance(paths, (str, Path)):
            files = [Path(paths)]
        else:
            files = [Path(p) for p in paths]
        if not files:
            raise FileNotFoundError(f"no images ({', '.join(IMAGE_EXTS)}) in {paths}")
        self.files = files
        self._cache: dict[int, np.ndarray] = {}

    def sample(self, rng, size):
        i = int(rng.integers(len(self.files)))
        if i not in self._cache:
            self._cache[i] = read_rgb(self.files[i])
        return _random_square(self._cache[i], rng, size)


class Mixed(BackgroundSource):
    """Each draw picks one of several sources with the given probabilities."""

    name = "mixed"

    def __init__(self, sources: list[BackgroundSource], probs: list[float] | None = None):
        self.sources = sources
        p = np.ones(len(sources)) if probs is None else np.asarray(probs, float)
        self.probs = p / p.sum()

    def sample(self, rng, size):
        return self.sources[int(rng.choice(len(self.sources), p=self.probs))].sample(rng, size)


BACKGROUND_KINDS = ("davis", "davis-inpaint", "mixed", "solid", "clutter", "synthetic", "natural", "procedural")


def _kept_sequences(spec: str, data_root) -> list[str]:
    """The DAVIS sequence names that ``KIND:exclude=SEQ[,SEQ...]`` leaves (ValueError naming the problem)."""
    kind, option = spec.split(":", 1)
    if not option.startswith("exclude=") or not option[len("exclude="):].strip(","):
        raise ValueError(f"background={spec!r}: expected {kind}:exclude=SEQ[,SEQ...]")
    excluded = {x for x in option[len("exclude="):].split(",") if x}
    names = [d.name for d, _ in davis_sequences(data_root)]
    unknown = sorted(excluded - set(names))
    if unknown:
        raise ValueError(f"background={spec!r}: no DAVIS sequence {unknown}; there are {names}")
    keep = [n for n in names if n not in excluded]
    if not keep:
        raise ValueError(f"background={spec!r} excludes every DAVIS sequence ({names}): use --background solid "
                         "or a folder of images")  # fmt: skip
    return keep


def make_background_source(spec: str = "mixed", data_root=None) -> BackgroundSource:
    """'davis' | 'davis-inpaint' | 'mixed' (davis 70 %, inpainted 30 %) | 'solid' | 'clutter' |
    'synthetic' (clutter 70 %, solid 30 %; no data needed) | 'natural' (:class:`Natural`) |
    'procedural' (natural 60 %, clutter 30 %, solid 10 %; no data needed) | a folder/file of images.

    A DAVIS kind may name sequences to leave out, ``KIND:exclude=SEQ[,SEQ...]`` (e.g.
    ``mixed:exclude=camel,dog``), so that collections for a model scored on those clips never show
    their backgrounds. Unknown names and an exclusion that leaves no sequence raise ValueError.
    """
    kind, sequences = spec, None
    if isinstance(spec, str) and ":" in spec and spec.split(":", 1)[0] in ("davis", "davis-inpaint", "mixed"):
        kind, sequences = spec.split(":", 1)[0], _kept_sequences(spec, data_root)
    if kind == "solid":
        return Solid()
    if kind == "clutter":
        return Clutter()
    if kind == "synthetic":
        return Mixed([Clutter(), Solid()], [0.7, 0.3])
    if kind == "natural":
        return Natural()
    if kind == "procedural":
        return Mixed([Natural(), Clutter(), Solid()], [0.6, 0.3, 0.1])
    if kind == "davis":
        return DavisRegions(data_root, sequences=sequences)
    if kind == "davis-inpaint":
        return DavisInpainted(data_root, sequences=sequences)
    if kind == "mixed":
        return Mixed([DavisRegions(data_root, sequences=sequences), DavisInpainted(data_root, sequences=sequences)],
                     [0.7, 0.3])  # fmt: skip
    if Path(spec).exists():
        return ImageFolder(spec)
    raise ValueError(f"background={spec!r}: expected one of {', '.join(BACKGROUND_KINDS)} or an existing image folder")
