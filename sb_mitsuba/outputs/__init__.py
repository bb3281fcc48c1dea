"""Outputs: what a run writes: the final texture, previews, close-ups and ``run.json``
(``outputs``) and the mesh export to OBJ/GLB (``export``).

Imports the stages below it; it must not import batch or the CLI.
"""
