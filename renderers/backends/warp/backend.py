"""The Warp renderer: tile-binned forward kernel, face-major hand-written backward kernel.

Imported only by the loader in ``__init__.py`` (it imports warp). Tensors are shared with warp
zero-copy (array descriptors of their memory); a CUDA tensor is computed on its own GPU, on torch's current
stream. On CPU a warp launch runs on one thread, and warp releases the GIL while it runs, so
each launch is split over ``threads()`` Python threads: the forward (a thread per tile on the CPU,
``forward_tiles``; per pixel on CUDA) over disjoint ranges of tile rows (balanced by the faces
binned to their tiles), the backward over disjoint ranges of faces
(balanced by the pixels of their grown boxes), each into ``_CHUNKS_PER_THREAD`` chunks per
thread. Every output element is written by one kernel thread only on the CPU, so results and
gradients are bit-identical run to run, whatever the thread count. On the CPU a forward that a
backward will follow keeps per-pair records (keep, nearest edge, D, z_p) that the backward reads
back instead of recomputing them. On CUDA the forward is as deterministic and keeps no records;
the backward runs a thread per face and band of rows (``_rows_per_thread``), each into its own slot
of a partial buffer (``_Setup.band_slots``), and ``band_sum`` adds a face's slots in band order: no
float atomics, so CUDA gradients are bit-identical run to run too.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import torch
import warp as wp
from warp._src.types import array_t  # the descriptor wp.launch takes as is (no per-call wp.array)

from ... import binning
from ...checks import texels_per_side
from ...constants import RGB_CODES, mode_codes
from ...settings import RasterSettings
from .._autograd import refuse_double_backward
from . import kernels as K

_THREADS_ENV = "VMR_WARP_THREADS"
# Below this many pixel-face candidates a CPU call runs in one launch: splitting costs more than it saves.
_MIN_SPLIT_WORK = 20_000
# Below this many faces (all images) the per-face setup kernels run in one launch.
_MIN_SETUP_SPLIT = 4096
# A split CPU launch has this many chunks per thread, taken by the threads as they come free: a
# thread that the OS holds back (other processes on the cores) leaves its chunks to the others.
_CHUNKS_PER_THREAD = 4

TILE_SIZE = binning.TILE_SIZE

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_loaded: set = set()
_load_lock = threading.Lock()


def threads() -> int:
    """CPU threads a launch is split over: ``$VMR_WARP_THREADS`` or the number of cores this process may use."""
    value = os.environ.get(_THREADS_ENV)
    if value:
        try:
            n = int(value)
        except ValueError:
            raise ValueError(f"{_THREADS_ENV}={value!r}: expected a positive integer") from None
        if n < 1:
            raise ValueError(f"{_THREADS_ENV}={value!r}: expected a positive integer")
        return n
    return _CORES


_CORES = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def _executor(n: int) -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None or _pool._max_workers < n:
            if _pool is not None:
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="vmr-warp")
        return _pool


def _scalar(dtype: torch.dtype):
    return wp.float64 if dtype == torch.float64 else wp.float32


_TORCH_OF = {wp.float32: torch.float32, wp.float64: torch.float64, wp.int32: torch.int32, wp.int64: torch.int64,
             wp.uint8: torch.uint8}  # fmt: skip


def _wp(t: torch.Tensor, dtype) -> array_t:
    """A flat contiguous tensor as a warp array descriptor (zero-copy; ``dtype`` = the kernel
    argument's warp dtype, checked here since warp takes a descriptor as is). The tensor must stay
    alive until the launch is enqueued. An empty tensor becomes a 1-element dummy."""
    if t.dtype != _TORCH_OF[dtype] or not t.is_contiguous():
        raise TypeError(f"internal: a {t.dtype} tensor (contiguous: {t.is_contiguous()}) for a {dtype} warp array")
    if t.numel() == 0:
        t = _dummy(t.dtype, t.device)
    return array_t(data=t.data_ptr(), grad=0, ndim=1, shape=(t.numel(),), strides=(t.element_size(),))


_dummies: dict = {}


def _dummy(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    key = (dtype, str(device))
    if key not in _dummies:
        _dummies[key] = torch.zeros(1, dtype=dtype, device=device)
    return _dummies[key]


_streams: dict = {}


def _device_and_stream(device: torch.device):
    """(warp device, warp stream wrapping torch's current stream or None on CPU), cached."""
    if device.type != "cuda":
        key = ("cpu", 0)
        if key not in _streams:
            _streams[key] = (wp.device_from_torch(device), None)
        return _streams[key]
    ts = torch.cuda.current_stream(device)
    key = (str(ts.device), ts.cuda_stream)
    if key not in _streams:
        if len(_streams) > 64:
            _streams.clear()
        _streams[key] = (wp.device_from_torch(ts.device), wp.stream_from_torch(ts))
    return _streams[key]


class _Launcher:
    """Launches one kernel on the device of a tensor, split over CPU threads by chunk bounds."""

    def __init__(self, device: torch.device):
        self.device = device
        self.wp_device, self.stream = _device_and_stream(device)

    def __call__(self, kernel, bounds: list[tuple[int, int]], inputs_for, outer: int | None = None) -> None:
        """bounds: [(lo, hi)] chunks of the launch index; inputs_for(lo) -> the kernel's inputs;
        outer: the size of a slower launch dimension in front of it (not split), for 2-D kernels."""
        bounds = [(lo, hi) for lo, hi in bounds if hi > lo]
        if not bounds:
            return

        def launch(lo, hi):
            dim = hi - lo if outer is None else (outer, hi - lo)
            wp.launch(kernel, dim=dim, inputs=inputs_for(lo), device=self.wp_device, stream=self.stream)

        key = (kernel.key, str(self.wp_device))
        if key not in _loaded:  # first launch compiles or loads the module: once, on this thread
            with _load_lock:
                launch(*bounds[0])
                _loaded.add(key)
            bounds = bounds[1:]
        if len(bounds) <= 1 or self.device.type != "cpu":
            for lo, hi in bounds:
                launch(lo, hi)
            return
        pool = _executor(min(len(bounds), threads()))
        futures = [pool.submit(launch, lo, hi) for lo, hi in bounds]
        for fut in futures:
            fut.result()


def _split(weights: torch.Tensor, n: int) -> list[int]:
    """Cut points 0 = k_0 <= ... <= k_n = len(weights) giving n runs of about equal total weight."""
    total = len(weights)
    if n <= 1 or total == 0:
        return [0, total]
    csum = torch.cumsum(weights.double(), 0)
    targets = csum[-1] * torch.arange(1, n, dtype=torch.float64) / n
    cuts = torch.searchsorted(csum, targets).tolist()
    return [0] + [min(int(c) + 1, total) for c in cuts] + [total]


def _tile_bounds(bins: binning.TileBins, b: int, settings: RasterSettings) -> list:
    """CPU: tile ranges [lo, hi) (flat (b TY + ty) TX + tx order) for the forward, cut at tile rows,
    balanced by work."""
    h, w = settings.height, settings.width
    n_tiles = b * bins.tiles_y * bins.tiles_x
    counts = (bins.offsets[1:] - bins.offsets[:-1]).reshape(b, bins.tiles_y, bins.tiles_x).long()
    total_work = int(counts.sum()) * bins.tile_size**2
    n = threads()
    if n == 1 or total_work < _MIN_SPLIT_WORK:
        return [(0, n_tiles)]
    ts = bins.tile_size
    rows_in_tile_row = torch.tensor([min(ts, h - ty * ts) for ty in range(bins.tiles_y)], dtype=torch.float64)
    # work of a band of tile rows: candidates (faces x pixels) plus one per pixel
    work = (counts.sum(-1).double() * ts + w) * rows_in_tile_row  # (B, TY)
    cuts = _split(work.reshape(-1), n * _CHUNKS_PER_THREAD)
    return [(lo * bins.tiles_x, hi * bins.tiles_x) for lo, hi in zip(cuts[:-1], cuts[1:])]


def _image_bounds(b: int, f: int, device: torch.device) -> list:
    """CPU: face ranges [lo, hi) (flat b * F + f) of whole images, up to ``_CHUNKS_PER_THREAD`` runs of
    images per thread, for face_setup and tile_place: a face adds only to the tile counts and lists
    of its own image, so no two threads touch one tile and each tile still lists its faces in bf
    order."""
    n = min(threads() * _CHUNKS_PER_THREAD, b)
    if device.type != "cpu" or threads() <= 1 or n <= 1 or b * f < _MIN_SETUP_SPLIT:
        return [(0, b * f)]
    cuts = [b * i // n * f for i in range(n + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def _face_bounds(ranges: torch.Tensor, device: torch.device) -> list:
    """Face ranges [lo, hi) (flat b * F + f) for the backward, balanced by grown-box pixels."""
    n_bf = ranges.shape[0]
    if device.type != "cpu":
        return [(0, n_bf)]
    r = ranges.long()
    work = (r[:, 1] - r[:, 0] + 1).clamp(min=0) * (r[:, 3] - r[:, 2] + 1).clamp(min=0) + 1
    n = threads()
    if n == 1 or int(work.sum()) < _MIN_SPLIT_WORK:
        return [(0, n_bf)]
    cuts = _split(work, n * _CHUNKS_PER_THREAD)
    return list(zip(cuts[:-1], cuts[1:]))


# The kernels index flat arrays with 32-bit ints.
_INT32_LIMIT = 2**31 - 1


def _check_int32(*sizes: int) -> None:
    if max(sizes) > _INT32_LIMIT:
        raise ValueError(
            f"the warp backend indexes with 32-bit ints; an array of {max(sizes)} elements is too large: "
            "render fewer or smaller images, or fewer faces per call"
        )


class _Setup:
    """Per-face culling data of one call, computed by two warp kernels (few launches):

    ``boxes`` (B*F*4,) grown boxes (xlo, xhi, ylo, yhi) in fv's dtype, as ``binning.face_boxes``;
    ``ranges`` (B*F*4,) int32 inclusive pixel ranges (c0, c1, r0, r1), as
    ``binning.face_pixel_ranges``; ``bins`` the per-tile face lists, as ``binning.tile_bins``
    (tests/test_warp_backend.py compares all three with binning's torch versions). On the CPU the
    lists come from per-tile counts (face_setup) and a counting sort (tile_place, one thread per run of whole images); on
    CUDA from per-face entries (tile_entries) and a stable torch sort. ``exact`` (B*F*4,) int32
    the ranges narrowed to the pixels that pass the grown-box test; on the CPU ``rec_off`` (B*F,)
    int32 each face's first pair record (the exclusive sums of the exact boxes' pixels) and
    ``n_records`` their total (None, 0 on CUDA, which keeps no records). With ``for_backward`` where
    the backward runs in bands (``_rows_per_thread`` < the image height: CUDA), ``band_slots`` (B*F,)
    int32 each face's first slot of the partial gradients (exclusive sums of its bands) and
    ``n_slots`` their total (else None, 0). ``max_rows``: the most pixel rows of any face's ranges.
    """

    def __init__(self, fv: torch.Tensor, settings: RasterSettings, launch: _Launcher, kern: dict,
                 for_backward: bool = False):  # fmt: skip
        b, f = fv.shape[:2]
        n_bf = b * f
        dev = fv.device
        h, w, ts = settings.height, settings.width, TILE_SIZE
        tx, ty = -(-w // ts), -(-h // ts)
        n_keys = b * ty * tx
        on_cpu = dev.type == "cpu"
        self.boxes = torch.empty(n_bf * 4, dtype=fv.dtype, device=dev)
        self.ranges = torch.empty(n_bf * 4, dtype=torch.int32, device=dev)
        n_tiles = torch.empty(n_bf, dtype=torch.int32, device=dev)
        self.exact = torch.empty(n_bf * 4, dtype=torch.int32, device=dev)
        n_records = torch.empty(n_bf, dtype=torch.int32, device=dev)
        # CPU: counts[key + 1] = faces overlapping tile key (counts[0] = 0), summed into offsets
        counts = torch.zeros(n_keys + 1, dtype=torch.int32, device=dev) if on_cpu else _dummy(torch.int32, dev)
        fv_d = _wp(fv.reshape(-1), _scalar(fv.dtype))
        outs = [_wp(self.boxes, _scalar(fv.dtype)), _wp(self.ranges, wp.int32), _wp(n_tiles, wp.int32)]
        args = [fv_d, h, w, settings.scale, settings.sqrt_threshold, ts, f, tx, ty, int(on_cpu)]
        args += outs + [_wp(counts, wp.int32), _wp(self.exact, wp.int32), _wp(n_records, wp.int32)]
        launch(kern["face_setup"], _image_bounds(b, f, dev), lambda lo: args + [lo])
        rows = self.ranges.view(n_bf, 4)
        longest = (rows[:, 3] - rows[:, 2]).max().long() + 1
        self.rec_off, self.n_records = None, 0
        self.band_slots, self.n_slots = None, 0
        slots = ()  # the banded backward's slot total, read back with the other sizes
        per_band = _rows_per_thread(h, dev)
        if for_backward and per_band < h:
            bands = ((rows[:, 3] - rows[:, 2]).long() // per_band + 1).clamp(min=0)  # empty range: r1 = r0 - 1
            band_end = torch.cumsum(bands, 0)
            self.band_slots = (band_end - bands).to(torch.int32)
            slots = (band_end[-1],)
        if on_cpu:
            offsets = torch.cumsum(counts, 0, dtype=torch.int64)
            rec_end = torch.cumsum(n_records, 0, dtype=torch.int64)
            # one read-back for all: the tile entries and records to allocate, the backward's longest
            # box and its gradient slots
            total, self.n_records, self.max_rows, *n_slots = torch.stack(
                (offsets[-1], rec_end[-1], longest, *slots)
            ).tolist()
            self.n_slots = n_slots[0] if n_slots else 0
            self._check_total(total)
            self._check_total(self.n_records, "pixel-face records")
            self.rec_off = (rec_end - n_records).to(torch.int32)
            offsets = offsets.to(torch.int32)
            faces = torch.empty(total, dtype=torch.int32, device=dev)
            if total > 0:
                cursor = offsets[:-1].clone()
                args2 = [outs[1], f, ts, tx, ty, _wp(cursor, wp.int32), _wp(faces, wp.int32)]
                # one launch (one thread) per run of whole images: each tile's faces placed by one thread, in bf order
                launch(kern["tile_place"], _image_bounds(b, f, dev), lambda lo: args2 + [lo])
            self.bins = binning.TileBins(offsets, faces, ts, tx, ty)
            return
        ends = torch.cumsum(n_tiles, 0)  # int64
        total, self.max_rows, *n_slots = torch.stack((ends[-1], longest, *slots)).tolist()
        self.n_slots = n_slots[0] if n_slots else 0
        self._check_total(total)
        keys = torch.empty(total, dtype=torch.int32, device=dev)
        faces = torch.empty(total, dtype=torch.int32, device=dev)
        if total > 0:
            args2 = [outs[1], _wp(ends, wp.int64), f, ts, tx, ty, _wp(keys, wp.int32), _wp(faces, wp.int32)]
            launch(kern["tile_entries"], [(0, n_bf)], lambda lo: args2)
            keys, order = torch.sort(keys, stable=True)
            faces = faces[order]
        tiles = torch.arange(n_keys + 1, dtype=torch.int32, device=dev)
        offsets = torch.searchsorted(keys, tiles, out_int32=True)
        self.bins = binning.TileBins(offsets, faces, ts, tx, ty)

    @staticmethod
    def _check_total(total: int, what: str = "tile-face entries") -> None:
        if total >= 2**31:
            raise ValueError(f"{total} {what} exceed int32; render fewer or smaller images")


class _Lease:
    """A buffer of a :class:`_BufferPool` lent to one forward: it goes back to the pool when the lease
    is freed (with the autograd context that holds it, so never while a backward may still read it)."""

    def __init__(self, pool: _BufferPool, buffer: torch.Tensor):
        self.pool, self.buffer = pool, buffer

    def __del__(self):
        self.pool.give(self.buffer)


class _BufferPool:
    """CPU byte buffers (uint8, 1-D) for the forward's pair records, reused across calls: fresh
    buffers of 10-30 MB page-fault on every call. At most ``keep`` idle buffers are held (the
    largest); a lease takes the smallest idle one that is big enough, else a new one with 1/8
    slack."""

    def __init__(self, keep: int = 2):
        self.keep = keep
        self._idle: list[torch.Tensor] = []
        self._lock = threading.RLock()  # (give may run from a finalizer on a thread inside lease)

    def lease(self, nbytes: int) -> _Lease:
        with self._lock:
            fits = [b for b in self._idle if b.numel() >= nbytes]
            buf = min(fits, key=torch.Tensor.numel) if fits else None
            if buf is not None:
                self._idle = [b for b in self._idle if b is not buf]
        if buf is None:
            buf = torch.empty(nbytes + nbytes // 8, dtype=torch.uint8)
        return _Lease(self, buf)

    def give(self, buffer: torch.Tensor) -> None:
        with self._lock:
            self._idle = sorted(self._idle + [buffer], key=torch.Tensor.numel)[-self.keep :]


_RECORDS = _BufferPool()


def _texel_side(textures: torch.Tensor | None, settings: RasterSettings) -> int:
    """R of surface textures (B, F, R*R, 3); 1 for vertex colours or no textures (then unused)."""
    if textures is None or settings.texture_type != "surface":
        return 1
    return texels_per_side(textures.shape[2])


def _forward(fv: torch.Tensor, tex: torch.Tensor | None, settings: RasterSettings, rgb_mode: str | None = None,
             per_tile: bool | None = None, record: bool = False):  # fmt: skip
    """Run the forward kernel. fv (B, F, 3, 3) contiguous, tex (B, F, T, 3) contiguous or None (z-buffer,
    alpha only). ``rgb_mode`` given (the z-buffer's "hard"): the RGB work runs in that mode, whatever
    ``settings.channels``; otherwise ``settings.alpha_only`` skips it. ``per_tile``: run
    ``forward_tiles`` (a thread per tile) rather than ``forward`` (a thread per pixel); default
    on the CPU only (tests compare the two, which must agree bit for bit). ``record`` (for a
    backward; ``forward_tiles`` on the CPU only): each pixel-face pair that the forward walks leaves
    its keep, nearest edge, D and z_p in ``setup.rec_code`` (uint8), ``setup.rec_d`` and
    ``setup.rec_z`` (fv's dtype), one entry per pixel of each face's exact box (``setup.rec_off``),
    views of one buffer of ``_RECORDS`` lent to the caller as ``setup.rec_lease`` (keep it as long
    as the records may be read); all four None otherwise.

    Returns rgba (B, C, H, W) (C = 4, or 1 for alpha only), acc (exp(L) for soft prod, the D-sum for
    sum), shift, den (B*H*W,) of fv's dtype,
    winner (B*H*W,) int32, depth (B*H*W,) and the call's :class:`_Setup` (boxes and pixel ranges,
    reused by the backward).
    """
    b, f = fv.shape[:2]
    h, w = settings.height, settings.width
    dev, dt = fv.device, fv.dtype
    kern = K.kernels(_scalar(dt))
    _check_int32(b * 4 * h * w, fv.numel(), tex.numel() if tex is not None else 0)
    launch = _Launcher(dev)
    setup = _Setup(fv, settings, launch, kern, for_backward=record)
    bins = setup.bins
    n_pix = b * h * w
    channels = 4 if rgb_mode is not None else settings.out_channels
    rgba = torch.empty((b, channels, h, w), dtype=dt, device=dev)
    acc, shift, den, depth = (torch.empty(n_pix, dtype=dt, device=dev) for _ in range(4))
    winner = torch.empty(n_pix, dtype=torch.int32, device=dev)
    texels = tex.shape[2] if tex is not None else 3
    tex_in = tex if tex is not None else _dummy(dt, dev)
    dist, alpha, rgb, tmode, ds = mode_codes(settings)
    if rgb_mode is not None:
        rgb = RGB_CODES[rgb_mode]
    T = _scalar(dt)
    arrays = [_wp(fv.reshape(-1), T), _wp(setup.boxes, T), _wp(tex_in.reshape(-1), T),
              _wp(bins.offsets, wp.int32), _wp(bins.faces, wp.int32)]  # fmt: skip
    outputs = [_wp(rgba.reshape(-1), T), _wp(acc, T), _wp(shift, T), _wp(den, T), _wp(winner, wp.int32), _wp(depth, T)]
    s = settings
    scalars = [
        f, h, w, s.scale, bins.tiles_x, bins.tiles_y, bins.tile_size, texels, _texel_side(tex, s),
        s.sigma, s.gamma, s.threshold, s.near, s.far, s.far - s.near, s.bg_eps,
        _background(kern, s.background), dist, alpha, rgb, tmode, ds, int(tex is not None), channels,
    ]  # fmt: skip
    if per_tile is None:
        per_tile = dev.type == "cpu"
    setup.rec_d = setup.rec_z = setup.rec_code = setup.rec_lease = None
    if per_tile:  # a thread per tile, face-major inside it (bit-identical to "forward")
        record = record and dev.type == "cpu" and setup.n_records > 0
        if record:  # (stale contents are never read: the backward reads only what this forward writes)
            n, size = setup.n_records, torch.empty((), dtype=dt).element_size()
            setup.rec_lease = _RECORDS.lease(n * (2 * size + 1))
            buf = setup.rec_lease.buffer
            setup.rec_d = buf[: n * size].view(dt)
            setup.rec_z = buf[n * size : 2 * n * size].view(dt)
            setup.rec_code = buf[2 * n * size : n * (2 * size + 1)]
        rec_off = setup.rec_off if record else _dummy(torch.int32, dev)
        arrays += [_wp(setup.exact, wp.int32), _wp(rec_off, wp.int32)]
        outputs += [_wp(setup.rec_d if record else _dummy(dt, dev), T), _wp(setup.rec_z if record else _dummy(dt, dev), T),
                    _wp(setup.rec_code if record else _dummy(torch.uint8, dev), wp.uint8)]  # fmt: skip
        bounds = _tile_bounds(bins, b, s) if dev.type == "cpu" else [(0, b * bins.tiles_y * bins.tiles_x)]
        launch(kern["forward_tiles"], bounds, lambda lo: arrays + scalars + [int(record), lo] + outputs)
    else:  # a thread per pixel
        launch(kern["forward"], [(0, n_pix)], lambda lo: arrays + scalars + [lo] + outputs)
    return rgba, acc, shift, den, winner, depth, setup


def _backward(fv, tex, settings: RasterSettings, saved, grad_rgba: torch.Tensor, max_rows: int, n_slots: int):
    """Run the backward kernel -> (grad_fv (B, F, 3, 3), grad_tex like tex, None for alpha only).

    saved: (rgba, acc, shift, den, winner, boxes, ranges, exact, rec_off, rec_d, rec_z, rec_code,
    band_slots) of the forward (rec_d, rec_z, rec_code None where it kept no records; band_slots None
    where the backward is not banded); max_rows: the most rows of any face's pixel range; n_slots: the
    banded backward's gradient slots (``_Setup``). tex None with ``settings.alpha_only`` (grad_rgba
    (B, 1, H, W))."""
    rgba, acc, shift, den, winner, boxes, ranges, exact, rec_off, rec_d, rec_z, rec_code, band_slots = saved
    recorded = rec_d is not None
    banded = band_slots is not None
    b, f = fv.shape[:2]
    dev, dt = fv.device, fv.dtype
    kern = K.kernels(_scalar(dt))
    texels = tex.shape[2] if tex is not None else 3
    # the kernel's targets: the gradients themselves, or per-band slots that band_sum adds up
    slots = n_slots if banded else b * f
    _check_int32(slots * texels * 3)
    grad_fv = torch.zeros(slots * 9, dtype=dt, device=dev) if banded else torch.zeros_like(fv)
    if tex is None:
        grad_tex = _dummy(dt, dev)  # (the kernel writes no texel then)
    else:
        grad_tex = torch.zeros(slots * texels * 3, dtype=dt, device=dev) if banded else torch.zeros_like(tex)
    tex_in = tex if tex is not None else _dummy(dt, dev)
    s = settings
    T = _scalar(dt)
    dist, alpha, rgb, tmode, ds = mode_codes(s)
    head = [_wp(fv.reshape(-1), T), _wp(boxes, T), _wp(tex_in.reshape(-1), T), _wp(ranges, wp.int32),
            _wp(exact, wp.int32), _wp(rec_off if recorded else _dummy(torch.int32, dev), wp.int32),
            _wp(rec_d if recorded else _dummy(dt, dev), T), _wp(rec_z if recorded else _dummy(dt, dev), T),
            _wp(rec_code if recorded else _dummy(torch.uint8, dev), wp.uint8)]  # fmt: skip
    scalars = [
        f, s.height, s.width, s.scale, texels, _texel_side(tex, s),
        s.sigma, s.gamma, s.threshold, s.near, s.far, s.far - s.near,
        dist, alpha, rgb, tmode, ds, s.out_channels, int(recorded),
    ]  # fmt: skip
    grad_rgba = grad_rgba.contiguous()  # (kept referenced until the launch: descriptors hold no reference)
    tail = [_wp(rgba.reshape(-1), T), _wp(acc, T), _wp(shift, T), _wp(den, T), _wp(winner, wp.int32),
            _wp(grad_rgba.reshape(-1), T), _wp(grad_fv.reshape(-1), T), _wp(grad_tex.reshape(-1), T)]  # fmt: skip
    # CPU: one thread per face (launches split over cores by faces). CUDA: one thread per face and
    # band of rows of its box, so that big faces spread over many threads (banded: per-band slots)
    rows = _rows_per_thread(s.height, dev)
    bands = max(-(-max_rows // rows), 1)
    band_in = [_wp(band_slots if banded else _dummy(torch.int32, dev), wp.int32), int(banded)]
    launch = _Launcher(dev)
    launch(kern["backward"], _face_bounds(ranges.reshape(b * f, 4), dev),
           lambda lo: head + scalars + [lo, rows] + band_in + tail, outer=bands)  # fmt: skip
    if banded:
        grad_fv = _band_sum(launch, kern, grad_fv, band_slots, ranges, rows, 9, fv)
        if tex is not None:
            grad_tex = _band_sum(launch, kern, grad_tex, band_slots, ranges, rows, texels * 3, tex)
    return grad_fv, (grad_tex if tex is not None else None)


def _band_sum(launch: _Launcher, kern: dict, partial: torch.Tensor, band_slots: torch.Tensor, ranges: torch.Tensor,
              rows: int, width: int, like: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """The per-face sums (in band order) of a banded backward's partial gradients: ``like``'s shape,
    ``width`` entries per face (9 corner values, or texels * 3)."""
    out = torch.empty_like(like)  # every entry written by band_sum
    T = _scalar(like.dtype)
    args = [_wp(partial, T), _wp(band_slots, wp.int32), _wp(ranges, wp.int32), rows, width, _wp(out.reshape(-1), T)]
    launch(kern["band_sum"], [(0, out.numel())], lambda lo: args)
    return out


def _rows_per_thread(height: int, device: torch.device) -> int:
    """Rows of a face's box one backward thread walks: all of them on CPU (one thread per face,
    nothing shared between threads), 1 or 2 on CUDA (each thread of a face writes its own slot of
    the partial gradients; threads past the box's last row return at once)."""
    if device.type != "cuda":
        return max(height, 1)
    return 1 if height <= 256 else 2


_backgrounds: dict = {}


def _background(kern: dict, rgb: tuple):
    """The background colour as the kernel's vec3 (cached: building one costs a few microseconds)."""
    key = (id(kern["vec3"]), tuple(rgb))
    if key not in _backgrounds:
        _backgrounds[key] = kern["vec3"](*rgb)
    return _backgrounds[key]


def _saved_setup(setup: _Setup) -> tuple:
    """What the backward reads of a forward's setup (the tail of _backward's ``saved``)."""
    records = (setup.rec_off, setup.rec_d, setup.rec_z, setup.rec_code)
    return (setup.boxes, setup.ranges, setup.exact, *records, setup.band_slots)


class _Rasterize(torch.autograd.Function):
    """face_vertices (B, F, 3, 3), textures (B, F, T, 3) -> rgba (B, 4, H, W); exact hand-written backward."""

    @staticmethod
    def forward(ctx, face_vertices, textures, settings):
        fv = face_vertices.detach().contiguous()
        tex = textures.detach().contiguous()
        rgba, acc, shift, den, winner, _, setup = _forward(fv, tex, settings, record=any(ctx.needs_input_grad[:2]))
        ctx.settings, ctx.sizes, ctx.rec_lease = settings, (setup.max_rows, setup.n_slots), setup.rec_lease
        ctx.save_for_backward(fv, tex, rgba, acc, shift, den, winner, *_saved_setup(setup))
        return rgba

    @staticmethod
    def backward(ctx, grad_rgba):
        refuse_double_backward("warp")
        fv, tex, *saved = ctx.saved_tensors
        if not (ctx.needs_input_grad[0] or ctx.needs_input_grad[1]):
            return None, None, None
        grad_fv, grad_tex = _backward(fv, tex, ctx.settings, saved, grad_rgba, *ctx.sizes)
        return (
            grad_fv if ctx.needs_input_grad[0] else None,
            grad_tex if ctx.needs_input_grad[1] else None,
            None,
        )


class _RasterizeAlpha(torch.autograd.Function):
    """face_vertices (B, F, 3, 3) -> alpha (B, 1, H, W) (``settings.alpha_only``): the same kernels
    with the RGB work switched off, the same hand-written backward of the coverage."""

    @staticmethod
    def forward(ctx, face_vertices, settings):
        fv = face_vertices.detach().contiguous()
        alpha, acc, shift, den, winner, _, setup = _forward(fv, None, settings, record=ctx.needs_input_grad[0])
        ctx.settings, ctx.sizes, ctx.rec_lease = settings, (setup.max_rows, setup.n_slots), setup.rec_lease
        ctx.save_for_backward(fv, alpha, acc, shift, den, winner, *_saved_setup(setup))
        return alpha

    @staticmethod
    def backward(ctx, grad_alpha):
        refuse_double_backward("warp")
        fv, *saved = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None
        grad_fv, _ = _backward(fv, None, ctx.settings, saved, grad_alpha, *ctx.sizes)
        return grad_fv, None


class WarpRenderer:
    """The ``"warp"`` backend (see the package docstring)."""

    name = "warp"
    devices = ("cpu", "cuda")
    supports_float64 = True
    supports_double_backward = False  # hand-written backward kernel: create_graph=True raises
    deterministic = ("cpu", "cuda")  # every element summed in a fixed order (CUDA backward: band slots)

    def rasterize(self, face_vertices: torch.Tensor, textures: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
        """face_vertices (B, F, 3, 3), textures (B, F, R*R, 3) or (B, F, 3, 3) -> rgba (B, 4, H, W).

        Same dtype and device as the inputs; differentiable w.r.t. both through autograd.
        Concretely, ``rgba[b, :3, r, c]`` is the colour and ``rgba[b, 3, r, c]`` the alpha at the
        centre of pixel (r, c), row 0 at the top. With ``settings.alpha_only``: textures None ->
        alpha (B, 1, H, W), differentiable w.r.t. face_vertices.
        """
        if settings.alpha_only:
            return _RasterizeAlpha.apply(face_vertices, settings)
        return _Rasterize.apply(face_vertices, textures, settings)

    def zbuffer(self, face_vertices: torch.Tensor, settings: RasterSettings) -> tuple[torch.Tensor, torch.Tensor]:
        """face_vertices (B, F, 3, 3) -> depth (B, H, W) of the hard-RGB winner, face index (B, H, W) int64.

        Both are -1 where no face wins; no gradient.
        """
        b = face_vertices.shape[0]
        h, w = settings.height, settings.width
        with torch.no_grad():
            fv = face_vertices.detach().contiguous()
            *_, winner, depth, _ = _forward(fv, None, settings, rgb_mode="hard")
        return depth.reshape(b, h, w), winner.reshape(b, h, w).long()
