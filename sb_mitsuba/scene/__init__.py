"""Scene: the inputs as files and arrays: images read and written at their depth
(``imageio``), colour conversion and matching (``color``), the textured mesh and its Mitsuba
scene (``scene``), its UV charts in texture space (``charts``), the Fibonacci-sphere and held-out
cameras (``views``), and synthetic scenes with known answers (``synthetic``).

The bottom stage: imports only the top-level ``errors``, ``config`` and ``cache``; it must not
render, and must not import any other stage.
"""
