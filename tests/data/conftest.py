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
        pytest.skip(f"needs the shared data ({need} is absent; data root from {origin}): set {DATA_ENV}=DIR "
                    f"to the folder holding {'/'.join(parts) or 'ro_me_animals/, davis2016/, ...'}")
    return root


@pytest.fixture(scope="session")
def need_data():
    """``need_data("davis2016", ...)`` -> the data root, or a skip naming the missing path and VMR_DATA."""
    return _need_data
