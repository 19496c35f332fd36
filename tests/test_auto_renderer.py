"""renderers.auto: "auto" picks the first available backend of the preference order for the device."""

import pytest
import torch

import renderers
from renderers import auto
from renderers.registry import BackendUnavailableError


def _expected(device: str, skip=()) -> str:
    for name in auto.PREFERENCE:
        if name in skip or renderers.available().get(name) != "available":
            continue
        if torch.device(device).type in renderers.get(name).devices:
            return name
    raise AssertionError("no backend")


def test_fastest_follows_the_preference_order():
    assert auto.PREFERENCE == ("drjit", "warp", "torch")
    assert auto.fastest("cpu") == _expected("cpu")
    assert auto.resolve("auto", "cpu") == _expected("cpu")


def test_fastest_skips_unavailable_backends(monkeypatch):
    real_get = auto.get
    first = _expected("cpu")

    def get(name, device=None):
        if name == first:
            raise BackendUnavailableError(f"{name} pretended missing")
        return real_get(name, device=device)

    monkeypatch.setattr(auto, "get", get)
    assert auto.fastest("cpu") == _expected("cpu", skip=(first,))


def test_resolve_checks_explicit_names():
    assert auto.resolve("torch", "cpu") == "torch"
    with pytest.raises(BackendUnavailableError, match="unknown renderer 'nope'"):
        auto.resolve("nope", "cpu")


def test_usable_devices_are_what_torch_can_reach():
    devices = auto.usable_devices("torch")
    assert devices[0] == "cpu"
    assert ("cuda" in devices) == torch.cuda.is_available()
