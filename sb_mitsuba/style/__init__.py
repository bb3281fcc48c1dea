"""Style: the paintings as the loss sees them: loading and preparing a style (``style``),
VGG-19 features (``features``), rotated copies (``rotation``), the direction-keyed dictionary
(``dictionary``) and the feature distances to it: directional NNFM, Gram, TV (``loss``).

Imports ``scene`` and ``flow``; it must not render, and must not import guidance, evaluation or
the optimization.
"""
