"""Backends, one folder each; importing this package registers every backend by name.

Each backend's heavy dependency is imported lazily by its loader, so this import is cheap.
Registration order (torch first: the reference) is the order of ``renderers.known()``.
"""

# ruff: noqa: I001
from . import torch as _torch  # noqa: F401
from . import warp as _warp  # noqa: F401
from . import drjit as _drjit  # noqa: F401
