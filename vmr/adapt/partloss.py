"""The part-correspondence loss (:mod:`vmr.adapt.parts`) behind :class:`vmr.adapt.adapt.PartLoss`.

:class:`PartLossAdapter` turns a :class:`vmr.adapt.parts.PartCorrespondence` into the seam
:func:`vmr.adapt.adapt.adapt` calls: at each window start it hands the window's crops, masks,
frame numbers and withheld frames to ``prepare_window`` with the texels and texel visibility the
model predicts for them (eval mode, no gradient, the video's camera offset applied: visibility
depends on the camera), and at each iteration it maps the batch's window positions to frame
numbers for ``loss``.
"""

from __future__ import annotations

import torch

from vmr.model.model import CategoryModel


class PartLossAdapter:
    """A :class:`vmr.adapt.adapt.PartLoss` over a ``PartCorrespondence`` (``parts``).

    ``last_window`` holds the dict ``prepare_window`` returned for the current window.
    """

    def __init__(self, parts):
        self.parts = parts
        self.context = None
        self.last_window: dict | None = None

    def begin_window(self, context) -> None:
        self.context = context
        model, objective = context.model, context.objective
        ids = [int(i) for i in context.frame_indices]
        withheld = [i for i, keep in zip(ids, context.targets.tolist()) if not keep]

        @torch.no_grad()
        def texels(positions: list[int]):
            was = model.training
            model.eval()
            try:
                tex, vis = [], []
                for s in range(0, len(positions), 8):
                    rec = context.reconstruct(context.images[positions[s:s + 8]])
                    tex.append(rec.texels)
                    vis.append(objective.texel_visibility(model, rec))
            finally:
                model.train(was)
            return torch.cat(tex), torch.cat(vis)

        frames = context.images.permute(0, 2, 3, 1).cpu().numpy()
        masks = context.masks.cpu().numpy() > 0.5
        self.last_window = self.parts.prepare_window(frames, masks, ids, texels, withheld=withheld)

    def loss(self, rec, positions: torch.Tensor) -> torch.Tensor:
        """Scalar part loss of the batch; positions (B,) within the current window."""
        if self.context is None:
            raise RuntimeError("PartLossAdapter.loss before begin_window")
        ids = [int(self.context.frame_indices[int(p)]) for p in positions]
        return self.parts.loss(rec.verts, rec.camera, ids)


def make_part_loss(model: CategoryModel, propagator="flow", num_parts: int = 6) -> PartLossAdapter:
    """The part loss of ``model``: N_p stripes propagated by ``propagator``: "flow" (dense DIS optical
    flow, the default) or any ``vmr.adapt.parts.PartPropagator`` (e.g. a ``TrackPropagator`` of
    ground-truth tracks, indexed by the items' frame numbers)."""
    from vmr.adapt.parts import FlowPropagator, PartConfig, PartCorrespondence

    if isinstance(propagator, str):
        if propagator != "flow":
            raise ValueError(f"propagator={propagator!r}: expected 'flow' or a vmr.adapt.parts.PartPropagator")
        propagator = FlowPropagator()
    return PartLossAdapter(PartCorrespondence.for_model(model, propagator, PartConfig(num_parts=num_parts)))
