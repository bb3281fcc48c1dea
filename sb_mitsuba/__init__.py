"""sb_mitsuba: Style Brush guided style transfer for textured meshes, on Mitsuba 3."""

__version__ = "0.1.0"
