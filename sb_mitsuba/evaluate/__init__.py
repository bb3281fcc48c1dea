"""Evaluate: held-out metrics of a finished texture, whichever method made it: direction
alignment, SWD, NNFM and Gram distances on held-out views (``metrics``) and texture-space noise,
structure and UV orientation (``texture_metrics``).

Imports the stages below it (scene, render, flow, guidance, style); it must not import the
optimization, so an evaluation cannot depend on how a texture was made.
"""
