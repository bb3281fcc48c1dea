"""Guidance: the artist's contour lines as direction fields: the guidance texture rendered per
view, its contour edges, distance transform, ETF and angle sets, the texture-space field, the
guidance generator and the direction previews (``guidance``).

Imports ``scene``, ``render`` and ``flow``; it must not import the style side, evaluation or the
optimization.
"""
