"""Timing and memory helpers: synchronized wall clocks, robust summaries, peak-RSS sampling.

- :func:`sync` waits for queued device work (``torch.cuda.synchronize``) so a timer brackets the
  whole computation, not its launch.
- :func:`summarize` turns repeated times into median, quartiles (IQR), min and max.
- :class:`PeakMemory` measures the peak memory of a block: on CPU the resident set size sampled
  by a background thread (tracemalloc does not see torch's allocations), relative to the RSS just
  before the block, plus the growth of ``ru_maxrss``; on CUDA ``torch.cuda.max_memory_allocated``.
"""

from __future__ import annotations

import os
import resource
import statistics
import threading
import time
from contextlib import contextmanager

import torch

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
# RSS sampling period: short enough to catch a backward pass's peak (which lasts milliseconds
# at the smallest sizes), long enough that the sampler costs nothing measurable.
SAMPLE_PERIOD_S = 0.002


def release_free_memory() -> None:
    """Give freed heap memory back to the OS (glibc ``malloc_trim``) so that a following RSS peak
    shows what the next block allocates, not what earlier blocks left in the heap."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the RSS deltas are then lower bounds
        pass


def set_threads(n: int) -> None:
    """n CPU threads for torch, the warp backend's launches and Dr.Jit's LLVM pool (where available)."""
    import renderers

    os.environ["VMR_WARP_THREADS"] = str(n)
    torch.set_num_threads(n)
    if renderers.available().get("drjit") == "available":
        import drjit

        drjit.set_thread_count(n)


def apply_run_options(parser, args) -> None:
    """The benchmarks' shared ``--repeats`` / ``--threads`` options: both must be positive (a parser
    error naming the option otherwise); ``--threads`` N, when given, goes to :func:`set_threads`."""
    if args.repeats < 1:
        parser.error(f"--repeats={args.repeats}: expected a positive integer")
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads={args.threads}: expected a positive integer")
        set_threads(args.threads)


def sync(device: torch.device | str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def now() -> float:
    return time.perf_counter()


def rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc; falls back to ru_maxrss)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return maxrss_bytes()


def maxrss_bytes() -> int:
    """Peak RSS of the process so far (ru_maxrss is KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class PeakMemory:
    """Context manager: ``peak_bytes`` = peak memory above the level at entry during the block.

    On CPU, ``rss_peak_bytes`` is the sampled RSS peak minus the RSS at entry and
    ``maxrss_delta_bytes`` the growth of the process-lifetime peak (nonzero only when the block
    sets a new record); ``rss_abs_peak_bytes`` is the process's whole sampled RSS peak. Memory
    that an allocator frees and reuses (torch's, or a backend's pool) stays resident, so a block
    that fits in memory freed earlier shows a small or zero delta. On CUDA, ``cuda_peak_bytes`` is ``max_memory_allocated`` minus the
    allocated bytes at entry.
    """

    def __init__(self, device: torch.device | str):
        self.device = torch.device(device)
        self.rss_peak_bytes = 0
        self.rss_abs_peak_bytes = 0
        self.maxrss_delta_bytes = 0
        self.cuda_peak_bytes = None
        self._stop = threading.Event()
        self._thread = None

    def _sample(self):
        peak = self._base
        while not self._stop.wait(SAMPLE_PERIOD_S):
            v = rss_bytes()
            if v > peak:
                peak = v
        self._peak = max(peak, rss_bytes())

    def __enter__(self):
        if self.device.type == "cuda":
            sync(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self._cuda_base = torch.cuda.memory_allocated(self.device)
        self._base = rss_bytes()
        self._maxrss0 = maxrss_bytes()
        self._peak = self._base
        self._stop.clear()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        sync(self.device)
        self._stop.set()
        self._thread.join()
        self.rss_peak_bytes = max(0, self._peak - self._base)
        self.rss_abs_peak_bytes = self._peak
        self.maxrss_delta_bytes = max(0, maxrss_bytes() - self._maxrss0)
        if self.device.type == "cuda":
            self.cuda_peak_bytes = max(0, torch.cuda.max_memory_allocated(self.device) - self._cuda_base)
        return False

    @property
    def peak_bytes(self) -> int:
        return self.cuda_peak_bytes if self.cuda_peak_bytes is not None else self.rss_peak_bytes


@contextmanager
def timed(device, out: dict, key: str):
    """``with timed(dev, d, "fwd"): ...`` stores the synchronized wall time of the block in d[key]."""
    sync(device)
    t0 = now()
    yield
    sync(device)
    out[key] = now() - t0


def interleaved_times(step, names, device, repeats: int, warmup: int) -> dict[str, list[float]]:
    """Synchronized wall times of ``step(name)`` for each name, in rounds that run every name once (so
    load changes hit them alike); the first ``warmup`` rounds are not kept -> {name: [seconds] * repeats}."""
    times = {n: [] for n in names}
    for i in range(warmup + repeats):
        for n in names:
            sync(device)
            t0 = now()
            step(n)
            sync(device)
            if i >= warmup:
                times[n].append(now() - t0)
    return times


def summarize(times: list[float]) -> dict:
    """Median, quartiles, IQR, min, max and count of repeated times (seconds)."""
    if not times:
        return {"n": 0, "median": None, "q1": None, "q3": None, "iqr": None, "min": None, "max": None}
    xs = sorted(times)
    if len(xs) >= 4:
        q1, _, q3 = statistics.quantiles(xs, n=4, method="inclusive")
    else:  # too few runs for quartiles: report the range as the spread
        q1, q3 = xs[0], xs[-1]
    return {
        "n": len(xs),
        "median": statistics.median(xs),
        "q1": q1,
        "q3": q3,
        "iqr": q3 - q1,
        "min": xs[0],
        "max": xs[-1],
        "all": list(times),
    }
