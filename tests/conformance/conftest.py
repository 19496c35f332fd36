"""Fixtures parametrised over every registered backend: later backends join by registration alone."""

import pytest
import torch

import renderers
from tests.helpers import DEVICE

BACKENDS = renderers.known()


def _status(name):
    return renderers.available()[name]


@pytest.fixture(params=BACKENDS)
def backend(request):
    """Name of one registered backend; skipped (with the reason) when it is unavailable here."""
    status = _status(request.param)
    if status != "available":
        pytest.skip(f"backend {request.param!r} {status}")
    if DEVICE.type not in renderers.get(request.param).devices:
        pytest.skip(f"backend {request.param!r} does not run on {DEVICE}")
    return request.param


@pytest.fixture(params=[torch.float64, torch.float32], ids=["f64", "f32"])
def dtype(request):
    return request.param
