"""Flow: edge tangent flow (Kang 2007, ``etf``) and the structure-tensor orientation and
axial differences (``orientation``) of images: the direction fields that both the guidance and
the style side are built from.

Pure image math on arrays: imports only the top-level ``config``; it must not know about
meshes, views or the style dictionary.
"""
