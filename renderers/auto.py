"""``renderer="auto"``: the fastest backend that runs on a device, and the devices that work.

Preference order (:data:`PREFERENCE`), from the measured speed of one forward + backward and of a
``vmr fit`` step (README, ``benchmarks/results/{cpu,cuda}``): Dr.Jit, then Warp, then the pure
PyTorch backend, on the CPU and on CUDA alike. Backends registered later come after these three.
"""

from __future__ import annotations

import torch

from .registry import BackendUnavailableError, available, get, known

AUTO = "auto"
PREFERENCE: tuple[str, ...] = ("drjit", "warp", "torch")


def check_device(device: str | torch.device) -> torch.device:
    """``device`` as a ``torch.device`` this process can use.

    Raises:
        ValueError: not a device name torch knows, or CUDA asked for where torch sees no GPU
            (the message says why: no CUDA in this torch build, or no GPU visible).
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device {str(device)!r} is not a torch device name (cpu, cuda, cuda:1, ...): {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        why = "this torch build has no CUDA" if torch.version.cuda is None else "torch sees no GPU"
        raise ValueError(f"device {str(device)!r} is not usable here ({why}); use cpu")
    return dev


def usable_devices(name: str) -> tuple[str, ...]:
    """The device types backend ``name`` declares that this process can use: "cpu", and "cuda"
    where torch sees a GPU (every backend works on torch tensors, so none can use a GPU torch
    cannot). Raises ``BackendUnavailableError`` for an unknown or unavailable backend."""
    declared = get(name).devices
    return tuple(d for d in declared if d == "cpu" or (d == "cuda" and torch.cuda.is_available()))


def fastest(device: str | torch.device = "cpu") -> str:
    """Name of the first backend of :data:`PREFERENCE` (then any other registered one) that is
    available and runs on ``device``'s type.

    Raises:
        BackendUnavailableError: none does; the message lists each backend's status.
    """
    dev = check_device(device).type
    order = [n for n in PREFERENCE if n in known()] + [n for n in known() if n not in PREFERENCE]
    for name in order:  # loads backends in order and stops at the first that works (imports are slow)
        try:
            get(name, device=dev)
        except BackendUnavailableError:
            continue
        return name
    raise BackendUnavailableError(f"no renderer runs on device {dev!r}: {available()}")


def resolve(name: str, device: str | torch.device = "cpu") -> str:
    """``"auto"`` -> :func:`fastest` for ``device``; any other name is checked (``get(name, device)``)
    and returned. The device is checked first (:func:`check_device`)."""
    check_device(device)
    if name == AUTO:
        return fastest(device)
    get(name, device=device)
    return name
