"""Physically based references beside the backends (not backends themselves).

``renderers.reference.mitsuba``: box-filtered silhouette coverage and unbiased vertex gradients
from Mitsuba 3 (imported lazily; ``import renderers.reference`` never imports mitsuba).
"""

from .mitsuba import Coverage, available, cosine_similarity, render_coverage

__all__ = ["Coverage", "available", "cosine_similarity", "render_coverage"]
