"""The one data-root resolver of the project (assets, DAVIS, backgrounds, real videos).

Order: the argument (the CLI's ``--data-root``), else the ``VMR_DATA`` environment variable,
else ``../shared/data`` next to the project folder (resolved from this file, so the current
working directory plays no part). Nothing else is tried: there is no machine-specific fallback.
"""

from __future__ import annotations

import os
from pathlib import Path

#: The environment variable naming the data folder.
DATA_ENV = "VMR_DATA"
#: The project folder (the one holding ``vmr/`` and ``renderers/``).
PROJECT_ROOT = Path(__file__).resolve().parents[2]


def default_data_root() -> Path:
    """``<project>/../shared/data``: the project's convention when neither argument nor env var is set."""
    return PROJECT_ROOT.parent / "shared" / "data"


def data_root_candidate(data_root: str | Path | None = None) -> tuple[Path, str]:
    """(path, where it came from) by the order above, without checking that it exists."""
    if data_root is not None and str(data_root) != "":
        return Path(data_root), "the data_root argument / --data-root"
    env = os.environ.get(DATA_ENV, "")
    if env:
        return Path(env), f"the {DATA_ENV} environment variable"
    return default_data_root(), "the default <project>/../shared/data"


def resolve_data_root(data_root: str | Path | None = None, must_exist: bool = True, hint: str = "") -> Path:
    """The data folder: ``data_root`` if given, else ``$VMR_DATA``, else ``<project>/../shared/data``.

    Args:
        data_root: an explicit folder (e.g. the CLI's ``--data-root``), or None.
        must_exist: raise when the chosen folder is not a directory (else return it anyway).
        hint: a sentence appended to the error (e.g. which assets need no data).

    Raises:
        FileNotFoundError: ``must_exist`` and the folder is missing; the message names the folder,
            where it came from, ``--data-root`` and ``VMR_DATA``.
    """
    path, origin = data_root_candidate(data_root)
    if must_exist and not path.is_dir():
        msg = (f"data folder {path} (from {origin}) does not exist; pass --data-root DIR or set "
               f"{DATA_ENV}=DIR to the folder holding ro_me_animals/, davis2016/, ... "
               f"(default {default_data_root()})")  # fmt: skip
        raise FileNotFoundError(msg + (f". {hint}" if hint else ""))
    return path
