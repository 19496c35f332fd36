"""vmr: online-adapted mesh reconstruction of animals from video, on the ``renderers`` package."""

__version__ = "0.1.0"
