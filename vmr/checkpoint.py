"""Checkpoints of long jobs (``vmr fit``, the model trainer): atomic writes, clear reads, resume checks.

- :func:`atomic_torch_save` / :func:`atomic_write_text` / :func:`atomic_write` (any writer of a binary file
  object): write to a temporary file in the target's
  folder, flush it to disk, then ``os.replace`` it over the target, so a reader (or a resumed run
  after a crash or Ctrl-C) sees the old file or the new one, never half of one.
- :func:`load_checkpoint`: a missing file raises ``FileNotFoundError`` and an unreadable one
  :class:`vmr.errors.CheckpointError`, both naming the path.
- :func:`config_differences` / :func:`check_config`: which settings of a resumed run differ from
  the checkpoint's, with an allow-list of those that may (e.g. the step count, to extend a run).
- :func:`interrupt_guard`: turns the first Ctrl-C (or SIGTERM, as ``kill`` and batch schedulers
  send) into a request the training loop honours at a step boundary (so the saved state is that of a
  whole step); a second one interrupts at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import torch

from .errors import CheckpointError


def atomic_write(path, write) -> Path:
    """Call ``write(file object)`` on a temporary sibling of ``path``, fsync, then rename it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # only left when writing failed
    return path


def atomic_torch_save(obj, path) -> Path:
    """``torch.save(obj)`` to ``path`` atomically (see the module docstring); returns ``path``."""
    return atomic_write(path, lambda fh: torch.save(obj, fh))


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


RESUME_HINT = "delete it to start afresh"  # what a run that resumes from its own checkpoint tells the user


def load_checkpoint(path, map_location="cpu", weights_only: bool = True, hint: str = "") -> dict:
    """The dict saved at ``path`` by :func:`atomic_torch_save`.

    ``weights_only=True`` (the default) unpickles only tensors and plain containers / numbers /
    strings, so loading a file cannot run code; pass False only for files you wrote yourself.
    ``hint`` ends the message of an unreadable file (e.g. :data:`RESUME_HINT` for a run's own checkpoint;
    never advice to delete a file the user supplied).

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is not a readable torch checkpoint holding a dict (truncated,
            corrupt, another format); the message names the file and the reason.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head[:2] != b"PK" and head[:1] != b"\x80":  # torch.save writes a zip archive (legacy files: a pickle)
        what = "it is empty" if not head else f"it starts with {head!r}"
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read: not a PyTorch file ({what})"
                              f"{'; ' + hint if hint else ''}")  # fmt: skip
    try:
        data = torch.load(path, map_location=map_location, weights_only=weights_only)
    except Exception as exc:  # every unpickling / zip failure means the same to the caller; chained below
        reason = " ".join(str(exc).split())[:300]
        raise CheckpointError(
            f"checkpoint {str(path)!r} cannot be read ({type(exc).__name__}: {reason}); it is corrupt or "
            f"not a checkpoint{': ' + hint if hint else ''}"
        ) from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} holds a {type(data).__name__}, not a dict of state")
    return data


def config_differences(saved: Mapping, current: Mapping, allow: Iterable[str] = ()) -> dict[str, tuple]:
    """Settings whose values differ between a checkpoint's config and the current one.

    Args:
        saved, current: flat mappings of setting name -> value (e.g. ``dataclasses.asdict``).
        allow: names that may differ (left out of the result).

    Returns:
        {name: (saved value, current value)} in the current config's order, then names only the
        checkpoint has; a name missing on one side has the value ``"<absent>"`` there.
    """
    allowed = set(allow)
    absent = "<absent>"
    names = [k for k in current if k not in allowed] + [k for k in saved if k not in current and k not in allowed]
    out = {}
    for k in names:
        a, b = saved.get(k, absent), current.get(k, absent)
        if a != b:
            out[k] = (a, b)
    return out


def check_config(saved: Mapping, current: Mapping, allow: Iterable[str] = (), source="the checkpoint") -> None:
    """Raise :class:`CheckpointError` naming every differing setting (both values) outside ``allow``."""
    diff = config_differences(saved, current, allow)
    if diff:
        detail = "; ".join(f"{k}: checkpoint {a!r}, now {b!r}" for k, (a, b) in diff.items())
        may = f" (only {', '.join(sorted(set(allow)))} may change on resume)" if allow else ""
        raise CheckpointError(
            f"{source} was written with other settings: {detail}{may}; use the same settings, another output "
            "folder, or start without resuming"
        )


class InterruptGuard:
    """State of :func:`interrupt_guard`: ``requested`` after the first Ctrl-C or SIGTERM, ``forced``
    after a second; ``signal`` the first one's number (``signal.SIGINT`` or ``signal.SIGTERM``)."""

    def __init__(self) -> None:
        self.requested = False
        self.forced = False
        self.signal: int | None = None

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a Ctrl-C or SIGTERM came since the guard was entered (call at step boundaries)."""
        if self.requested:
            raise KeyboardInterrupt


# The handlers the guard replaces: a signal whose handler is anything else (ignored, as under
# ``nohup`` or ``&`` for SIGINT, or installed by the caller) is left alone.
_DEFAULT_HANDLERS = ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, signal.SIG_DFL))


@contextlib.contextmanager
def interrupt_guard() -> Iterator[InterruptGuard]:
    """Within the block, the first SIGINT or SIGTERM sets ``guard.requested`` instead of raising or
    ending the process; a second raises ``KeyboardInterrupt`` wherever the code is, with
    ``guard.forced`` True (the caller should not save state then: it may be mid-update). The previous
    handlers come back on exit.

    Off the main thread nothing is installed. A signal whose handler is not Python's default (an
    ignored SIGINT in a background job, or a handler someone else installed) is left as it is.
    """
    guard = InterruptGuard()
    if threading.current_thread() is not threading.main_thread():
        yield guard
        return

    def handler(signum, frame):
        if guard.requested:
            guard.forced = True
            raise KeyboardInterrupt
        guard.requested = True
        guard.signal = signum

    previous = {}
    for signum, default in _DEFAULT_HANDLERS:
        if signal.getsignal(signum) is default:
            previous[signum] = signal.signal(signum, handler)
    try:
        yield guard
    finally:
        for signum, handler_before in previous.items():
            signal.signal(signum, handler_before)
