"""Style preparation: the partial style of a painting's textured part (``style_min_contrast``)
on hand-made images."""

import numpy as np
import pytest

from sb_mitsuba.config import make_config
from sb_mitsuba.errors import InputError
from sb_mitsuba.style.style import Style, prepare_style, textured, textured_part


def stripes_beside_paper(h=64, w=128):
    """Grey stripes (period 8 px, values 0.1-0.9) on the left half, faintly noisy flat paper
    (luma std 0.005) on the right half, (h, w, 3) float32."""
    y = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    g = 0.5 + 0.4 * np.sin(2 * np.pi * y / 8)
    g[:, w // 2:] = 0.5 + 0.005 * np.random.default_rng(0).standard_normal((h, w - w // 2))
    return np.repeat(g[..., None], 3, 2).astype(np.float32)


def test_textured_hand_computed():
    # a ±0.1 checkerboard has luma std 0.1 in every odd window, a constant image 0
    y, x = np.indices((20, 20))
    checker = 0.5 + 0.1 * (((x + y) % 2) * 2 - 1)
    assert textured(checker, 0.09).all() and not textured(checker, 0.11).any()
    assert not textured(np.full((20, 20), 0.3), 1e-4).any()


def test_textured_part_is_the_stripes():
    part = textured_part(stripes_beside_paper(), 0.02)
    # the 9x9 window reaches 4 px past the stripes; the opening keeps whole shapes
    assert part[:, :60].all() and not part[:, 70:].any(), part.mean(0)


def test_min_contrast_makes_a_partial_style():
    img = stripes_beside_paper()
    notices: list[str] = []
    st, scaled = prepare_style(Style(img, name="half"), make_config("preview",
                               style_min_contrast=0.02), notices=notices)
    assert st.mask is not None and st.mask[:, :60].all() and not st.mask[:, 70:].any()
    assert any("textured part" in n and "half" in n for n in notices), notices
    assert all(m is not None and m.shape == im.shape[:2] for im, m in scaled)
    # with the user's own mask: both
    top = np.zeros(img.shape[:2], bool)
    top[:32] = True
    st2, _ = prepare_style(Style(img, top, name="half"),
                           make_config("preview", style_min_contrast=0.02))
    assert (st2.mask == (st.mask & top)).all()
    # off (the paper): the whole painting, no mask
    st0, scaled0 = prepare_style(Style(img, name="half"),
                                 make_config("preview", style_min_contrast=0))
    assert st0.mask is None and all(m is None for _, m in scaled0)


@pytest.mark.parametrize("flat_cols, partial", [(0, False), (8, False), (40, True),
                                                (64, True), (120, False), (128, False)])
def test_auto_min_contrast_takes_the_textured_part_of_a_painting_with_flat_ground(
        flat_cols, partial):
    """Auto (the default): a partial style where flat ground covers 15 % of the painting or
    more and the textured part as much; the whole painting otherwise (a few flat pixels are
    part of a style; an all-flat painting has no textured part to take)."""
    img = stripes_beside_paper()
    g = img[..., 0].copy()
    flat = g[:, 64:].copy()  # the flat paper of the helper, 64 columns wide
    stripes = np.tile(g[:, :8], (1, 16))
    g = stripes.copy()
    g[:, 128 - flat_cols:] = np.tile(flat, (1, 2))[:, :flat_cols]
    img = np.repeat(g[..., None], 3, 2)
    notices: list[str] = []
    st, _ = prepare_style(Style(img, name="p"), make_config("preview"), notices=notices)
    assert make_config("preview").style_min_contrast == -1
    assert (st.mask is not None) == partial, (flat_cols, None if st.mask is None
                                              else st.mask.mean())
    assert any("auto: flat ground covers" in n for n in notices) == partial, notices
    if partial:
        assert st.mask[:, :128 - flat_cols - 8].all() and not st.mask[:, 136 - flat_cols:].any()
        # a style-image mask of the user's is kept as given (it may keep the flat part)
        right = np.zeros(img.shape[:2], bool)
        right[:, 64:] = True
        st_u, _ = prepare_style(Style(img, right, name="p"), make_config("preview"))
        assert (st_u.mask == right).all()


def test_min_contrast_on_a_flat_painting_is_refused():
    flat = np.full((64, 128, 3), 0.5, np.float32)
    with pytest.raises(InputError, match="textured part.*keeps only 0.0%"):
        prepare_style(Style(flat, name="flat"), make_config("preview", style_min_contrast=0.02))
