"""Sliding windows over a video's frames, and which window reports each frame.

A video of N frames is cut into windows of ``size`` (N_w) consecutive frames, the starts ``stride``
(N_s) apart: [0, N_w), [N_s, N_s + N_w), ... The last window is clamped to end at the video's end
([N - N_w, N)), so every frame is covered and no window is shorter than N_w; a video shorter than
N_w is one window [0, N). Windows are half-open frame ranges in positions 0..N-1 of the sequence
(not the frames' numbers in their source video).

A frame covered by several windows is reported (its adapted prediction taken) from the last window
that contains it: the model at the end of that window has seen the frame's neighbourhood longest.
With ``AdaptConfig.blend_windows`` (an addition) the frames a window reports are instead a
cross-fade from the previous reporting window's model to this one's (:func:`fade_weights`): over
each window's reported frames the share of its own prediction grows linearly from about 0 to about
1, so the reported meshes do not jump where the reporting window changes. Only those two models
are mixed, both of which were adapted on windows that contain the frame.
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


def fade_weights(windows: list[Window], num_frames: int) -> list[dict[int, float]]:
    """Per window, {frame position: weight} of its predictions in the cross-fade (module docstring).

    Concretely, with S_k the positions that window k reports (:func:`reporting_windows`) and window
    k - 1 also contains, L = |S_k| and i a position's rank in S_k: window k gives those frames
    t = (i + 1) / (L + 1) and window k - 1 gives them 1 - t; every other frame window k reports (all
    of window 0's; those of a clamped last window past window k - 1's end) gets weight 1 from window
    k alone. So every weight is > 0 and a frame's weights sum to 1.
    """
    reporting = reporting_windows(windows, num_frames)
    out: list[dict[int, float]] = [{} for _ in windows]
    for k, w in enumerate(windows):
        mine = [p for p in w.positions if reporting[p] == k]
        shared = [p for p in mine if k > 0 and windows[k - 1].start <= p < windows[k - 1].stop]
        for p in mine:
            out[k][p] = 1.0
        for i, p in enumerate(shared):
            t = (i + 1) / (len(shared) + 1)
            out[k][p], out[k - 1][p] = t, 1.0 - t
    return out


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
