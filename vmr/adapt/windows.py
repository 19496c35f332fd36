"""Sliding windows over a video's frames, and which window reports each frame.

A video of N frames is cut into windows of ``size`` (N_w) consecutive frames, the starts ``stride``
(N_s) apart: [0, N_w), [N_s, N_s + N_w), ... The last window is clamped to end at the video's end
([N - N_w, N)), so every frame is covered and no window is shorter than N_w; a video shorter than
N_w is one window [0, N). Windows are half-open frame ranges in positions 0..N-1 of the sequence
(not the frames' numbers in their source video).

A frame covered by several windows is reported (its adapted prediction taken) from the last window
that contains it: the model at the end of that window has seen the frame's neighbourhood longest.
With ``AdaptConfig.blend_windows`` (an addition) it is instead the weighted mean of the predictions
of every window that contains it, each weighted by :func:`tent_weights`: a frame moves from one
window's model to the next gradually over their overlap instead of jumping where the reporting
window changes.
"""

from __future__ import annotations

from dataclasses import dataclass


def _positive(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}={value!r}: expected a positive integer")
    return value


@dataclass(frozen=True)
class Window:
    """Frames [start, stop) of the sequence; ``index`` its place in the list of windows."""

    index: int
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start

    @property
    def positions(self) -> range:
        """The window's frame positions, start..stop-1."""
        return range(self.start, self.stop)

    @property
    def middle(self) -> int:
        """The middle frame's position (the lower middle for an even length)."""
        return self.start + (len(self) - 1) // 2


def sliding_windows(num_frames: int, size: int, stride: int) -> list[Window]:
    """The windows of a ``num_frames`` video (module docstring).

    Concretely, the starts are 0, stride, 2 stride, ... while start + size < num_frames, then
    max(num_frames - size, 0) once (no repeat when the stride lands on it exactly); each window is
    [start, min(start + size, num_frames)).
    """
    n, size, stride = _positive(num_frames, "num_frames"), _positive(size, "size"), _positive(stride, "stride")
    if stride > size:
        raise ValueError(f"stride={stride} > size={size}: the windows would skip frames")
    starts = list(range(0, max(n - size, 0), stride))
    starts.append(max(n - size, 0))  # the clamped last window (the only one when n <= size)
    return [Window(i, s, min(s + size, n)) for i, s in enumerate(starts)]


def tent_weights(window: Window) -> list[float]:
    """(len(window),) weights of the window's frames in a blend: out[i] = min(i + 1, len(window) - i).

    Largest in the middle, 1 at both ends, so that in the overlap of two windows each frame's share of
    the later window grows linearly with its position.
    """
    n = len(window)
    return [float(min(i + 1, n - i)) for i in range(n)]


def reporting_windows(windows: list[Window], num_frames: int) -> list[int]:
    """(num_frames,) list: out[p] = index of the last window containing frame position p.

    Raises ValueError when some frame lies in no window (the windows do not cover the video).
    """
    out = [-1] * _positive(num_frames, "num_frames")
    for w in windows:  # later windows overwrite: the last one containing a frame wins
        for p in w.positions:
            if p >= num_frames:
                raise ValueError(f"window {w.index} [{w.start}, {w.stop}) passes the video's {num_frames} frames")
            out[p] = w.index
    missing = [p for p, w in enumerate(out) if w < 0]
    if missing:
        raise ValueError(f"frames {missing[:5]} lie in no window")
    return out
