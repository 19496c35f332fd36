"""What the backends' ``torch.autograd.Function``s share (no backend imports another; each imports this).

The protocol (``renderers.registry.Renderer.supports_double_backward``) lets a backend compute its
gradient by hand, without recording a graph of it; such a backend must refuse a second-order
request instead of returning a gradient whose own gradient would silently miss every
second-order term.
"""

from __future__ import annotations

import torch


class DoubleBackwardUnsupported(RuntimeError):
    """A backend without double backward was asked for a differentiable gradient (create_graph=True)."""


def refuse_double_backward(name: str) -> None:
    """Call first in a hand-written ``backward``: raises :class:`DoubleBackwardUnsupported` when
    torch runs it to build a graph of the gradient (``create_graph=True``, under which autograd
    runs backward functions with grad mode on)."""
    if torch.is_grad_enabled():
        raise DoubleBackwardUnsupported(
            f"renderer {name!r} does not support double backward (create_graph=True): its gradient is "
            "computed by hand, without a graph, so second derivatives (gradient penalties, Hessian-vector "
            "products) would be wrong; use renderer='torch' for them"
        )
