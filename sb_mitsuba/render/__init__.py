"""Render: the textured mesh seen from the views: the Mitsuba variant (``variant``) and its
plugins, the differentiable render and the texture lookup (``render``), fragments (pixel → UV,
``fragments``), texel footprints per pixel (``footprint``), the optimised window of a view
(``window``) and the UV seams (``seams``).

Imports ``scene`` and the top level; it must not import guidance, style, evaluation or the
optimization.
"""
