"""What counts as a user's mistake, for every ``vmr`` command.

The command line (``vmr.cli.main``) prints an exception of :data:`USER_ERRORS` as one line,
``vmr <command>: error: <message>``, and exits 2; anything else is a bug and keeps its
traceback (as do user errors under ``vmr --debug`` or ``VMR_DEBUG=1``). Library code raises the
ordinary types (``ValueError`` / ``TypeError`` naming the field, ``FileNotFoundError`` naming
the path); :class:`UserError` is for mistakes that fit none of them.
"""

from __future__ import annotations

import signal
from pathlib import Path

from renderers import BackendUnavailableError


class UserError(Exception):
    """A mistake in what the user asked for (an argument, a file, a setting), stated in the message."""


class MeshReadError(UserError, ValueError):
    """A mesh file exists but cannot be used: unreadable, corrupt, no faces, non-finite vertices.

    ``path`` is the file; the message names it and the reason.
    """

    def __init__(self, path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"mesh {str(self.path)!r}: {reason}")


class CheckpointError(UserError, ValueError):
    """A checkpoint file that cannot be read, or that does not fit the run asked for."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during a long job, after it saved its state.

    ``checkpoint`` is the file written (None when nothing could be saved); ``step`` / ``steps``
    say how far the job got; ``signum`` the signal that asked for the stop. The command line prints
    ``str(exc)`` with how to resume and exits with :attr:`exit_code` (130 for Ctrl-C, 143 for SIGTERM).
    """

    def __init__(self, message: str, checkpoint: Path | None = None, step: int | None = None,
                 steps: int | None = None, signum: int | None = None):  # fmt: skip
        super().__init__(message)
        self.checkpoint = checkpoint
        self.step = step
        self.steps = steps
        self.signum = int(signal.SIGINT) if signum is None else int(signum)

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by ``signum``: 128 + the signal's number."""
        return 128 + self.signum


# Exception types whose message is the whole story for a command-line user. KeyError: unknown
# names in a catalogue (assets); ImportError: an optional dependency missing, with its install hint.
USER_ERRORS: tuple[type[BaseException], ...] = (
    UserError,
    ValueError,
    TypeError,
    KeyError,
    ImportError,
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
    BackendUnavailableError,
)


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (a ``KeyError``'s without the quotes its ``str`` adds).

    An ``OSError`` that carries a file name but no message of its own gets "reason: 'path'".
    """
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        text = exc.args[0]
    elif isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.strerror}: {str(exc.filename)!r}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())
