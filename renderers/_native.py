"""Output of native libraries (C/C++ code writing to file descriptor 2 directly)."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator


@contextlib.contextmanager
def drop_native_stderr_lines(*fragments: str) -> Iterator[None]:
    """Within the block, lines written to the process's stderr (fd 2, Python or native) that
    contain any of ``fragments`` are dropped; every other line is written to stderr afterwards.

    For a library's one-off notices that cannot be switched off (Warp's "Could not find or load
    the NVIDIA CUDA driver" at ``wp.init()`` on a machine without a GPU).
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            kept = [ln for ln in capture.read().decode("utf-8", "replace").splitlines(keepends=True)
                    if not any(f in ln for f in fragments)]  # fmt: skip
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()
