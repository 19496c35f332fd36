"""Shared-data look-up for the data tests: the project's one resolver, and skips that say what to set."""

from __future__ import annotations

import pytest

from vmr.data.data_root import DATA_ENV, data_root_candidate


def _need_data(*parts: str):
    """The resolved data root when ``<root>/<parts...>`` exists, else skip saying how to provide it.

    The root is :func:`vmr.data.data_root.resolve_data_root`'s (``VMR_DATA``, else
    ``<project>/../shared/data``).
    """
    root, origin = data_root_candidate()
    need = root.joinpath(*parts)
    if not need.exists():
        rel = "/".join(parts)
        pytest.skip(f"needs {rel} in the data root {root} (from {origin}), which lacks it: set {DATA_ENV} to a "
                    f"data folder that has {rel} (see ../shared/data/README.md)")
    return root


@pytest.fixture(scope="session")
def need_data():
    """``need_data("davis2016", ...)`` -> the data root, or a skip naming the missing path and VMR_DATA."""
    return _need_data
