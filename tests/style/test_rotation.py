"""Rotated canvases of a style image (rotation.py); the rotation's sign convention against the
ETF is tested where the dictionary relies on it (test_dictionary.py)."""

import torch

from sb_mitsuba.style.rotation import rotate_image, rotated_canvas_size


def test_canvas_holds_the_rotated_image():
    assert rotated_canvas_size(10, 20, 0) == (10, 20)
    assert rotated_canvas_size(10, 20, 90) == (20, 10)
    h, w = rotated_canvas_size(64, 64, 45)
    assert h == w == 91  # 64·√2 = 90.5
    x = torch.ones(1, 64, 64)
    assert torch.equal(rotate_image(x, 0), x)
    assert rotate_image(x, 45).shape == (1, 91, 91)
