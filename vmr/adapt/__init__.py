"""vmr.adapt: online adaptation of a trained category model to one video (``vmr adapt``).

- :mod:`vmr.adapt.windows`: sliding windows and the window that reports each frame;
- :mod:`vmr.adapt.config`: :class:`AdaptConfig` / :class:`AdaptWeights` (the paper's settings);
- :mod:`vmr.adapt.losses`: the swap losses (texture and base-shape invariance) over a derangement;
- :mod:`vmr.adapt.adapt`: :func:`adapt` (the loop, camera hypotheses, checkpoints, resume) and the
  :class:`PartLoss` seam for the part-correspondence loss (``vmr.adapt.parts``);
- :mod:`vmr.adapt.partloss`: :class:`PartLossAdapter` (``vmr.adapt.parts`` behind that seam);
- :mod:`vmr.adapt.outputs`: meshes, masks, JSON, metrics, MP4, animated GLB;
- :mod:`vmr.adapt.cli`: ``add_adapt_command(sub)``.

Everything goes through the public APIs of ``renderers``, ``vmr.data`` and ``vmr.model``; this
package's import loads nothing else.
"""
