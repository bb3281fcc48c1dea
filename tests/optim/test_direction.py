"""Strokes follow the guide: the direction pipeline end to end on the UV plane (issue 12, item 1).

Conventions checked: the style dictionary's rotation sign and set labels (a feature whose strokes
run at angle a is labelled set(a)), the screen-space contour field against the analytic
projection of the guide's lines, and a short stylization whose UV-space stroke orientation turns
with the guide (a and a + 90°) and beats undirected NNFM.
"""

import math

import numpy as np
import pytest
import torch

from sb_mitsuba.evaluate import texture_metrics as tm
from sb_mitsuba.scene import synthetic


def test_dictionary_labels_follow_the_strokes_they_hold():
    """Unrestricted nearest neighbours of features of strokes at angle a carry the label set(a):
    the rotation sign and the (s − k) mod n bookkeeping of dictionary.py agree with VGG."""
    from sb_mitsuba.flow.etf import angle_sets, edge_tangent_flow
    from sb_mitsuba.scene.color import to_gray
    from sb_mitsuba.style.dictionary import rotated_features
    from sb_mitsuba.style.features import get_extractor

    tau, n = 30.0, 6
    st = torch.from_numpy(synthetic.stroke_style((96, 96), 0.0))
    img = st.permute(2, 0, 1).contiguous()
    ang, _ = edge_tangent_flow(to_gray(st), radius=3, iterations=2)
    sets = angle_sets(torch.as_tensor(ang), tau).long()
    ex = get_extractor("cpu", 4)
    valid = torch.ones(96, 96, dtype=torch.bool)
    feats, labels = zip(*(rotated_features(img, sets, valid, k, tau, ex) for k in range(n)),
                        strict=True)
    feats, labels = torch.cat(feats), torch.cat(labels)
    mean = feats.mean(0)
    keys = torch.nn.functional.normalize(feats - mean, dim=1)
    for a in (30.0, 60.0, 120.0):
        q = synthetic.stroke_style((64, 64), a, seed=5)
        qf = ex(torch.from_numpy(q).permute(2, 0, 1)[None])[0].flatten(1).T
        nn = (torch.nn.functional.normalize(qf - mean, dim=1) @ keys.T).argmax(1)
        hist = torch.bincount(labels[nn], minlength=n)
        assert int(hist.argmax()) == round(a / tau) % n, (a, hist.tolist())
        assert float(hist.max()) > 0.5 * len(nn), (a, hist.tolist())


def _projected_line_angle(uv, mask, tex_size, angle):
    """(R-1, R-1) screen angle of texture direction ``angle`` through the UV Jacobian, + valid."""
    uv = np.asarray(uv, np.float64) * tex_size
    ok = mask[:-1, :-1] & mask[:-1, 1:] & mask[1:, :-1]
    jac = np.stack([uv[:-1, 1:] - uv[:-1, :-1], uv[1:, :-1] - uv[:-1, :-1]], -1)
    t = np.array([math.cos(angle), math.sin(angle)])
    p = np.linalg.inv(jac[ok] + 1e-12 * np.eye(2)) @ t
    return np.mod(np.arctan2(p[:, 1], p[:, 0]), math.pi), ok


def test_contour_field_follows_the_projected_guide_lines(variant, tmp_path):
    from sb_mitsuba.guidance.guidance import contour_fields, rendered_guides
    from sb_mitsuba.render.footprint import footprint_cosine, texels_per_pixel, widen_lines
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.views import make_views

    size, angle = 256, math.radians(30.0)
    mesh = synthetic.plane_mesh(2)
    frags = render_fragments(mesh, make_views(mesh.vertices, 12, 96), cache_dir=tmp_path)
    guide = synthetic.line_guide(size, 30.0)
    errs = {}
    for name, g in (("raw", guide), ("widened", widen_lines(guide, texels_per_pixel(
            frags, (size, size))))):
        guides, masks = rendered_guides(g, frags)
        ang, _ = contour_fields(guides, masks, radius=2, iterations=2, tau_deg=10)
        e = []
        for i in range(len(frags)):
            m = frags.mask(i).numpy()
            if m.sum() < 100:
                continue
            pa, ok = _projected_line_angle(frags.uv(i).numpy(), m, size, angle)
            cos = footprint_cosine(frags.uv(i).numpy(), m, (size, size))[:-1, :-1][ok]
            d = tm.axial_difference_deg(pa, ang[i].numpy()[:-1, :-1][ok])
            e.append(d[cos >= 0.3])
        errs[name] = float(np.concatenate(e).mean())
    assert errs["widened"] < 10.0 and errs["widened"] < 0.5 * errs["raw"], errs


# --- the short run -------------------------------------------------------------------------------

#: Tolerance (degrees) on the dominant orientation. Sabotaged pipelines are 45° (angle sets
#: ignored: the style's own 0° strokes) or 90° (rotation sign flipped: strokes at −a) off.
TOL = 25.0
#: Tolerance on |(difference of the two runs' dominant orientations) − 90°|; measured 22.7°.
TURN_TOL = 30.0

RUN = dict(n_views=16, render_size=96, texture_size=256, iterations=40, scales=1,
           style_size=96, tau=15.0, style_etf_radius=3, style_etf_iterations=2,
           contour_etf_radius=2, contour_etf_iterations=2, checkpoint_every=1000,
           search_precision="fp32",
           # The constant rate: the cosine decay (lr_end = 0.1, a fix for texel noise over
           # hundreds of steps) leaves a 40-step run about half its movement (per-texel error
           # 31.6° at 45° with it, against 25° without).
           lr_end=1.0,
           # The paper's loss: the directional NNFM alone. The orientation term (on by default)
           # pulls strokes along the angle sets even with a broken dictionary (rotation sign
           # flipped), so these runs test the dictionary and the search without it; it has
           # its own test below.
           orient_weight=0.0)


def plane_run(method: str, angle: float, cache, **over) -> dict:
    """A short stylization of the plane with synthetic 0° strokes and lines at ``angle``;
    returns the UV alignment report of the result (in the guide's frame)."""
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.optimize import Style, stylize
    from sb_mitsuba.outputs.outputs import final_texture
    from sb_mitsuba.render.fragments import render_fragments

    cfg = make_config("tiny", method=method, **{**RUN, **over})
    scene = synthetic.plane_scene(synthetic.line_guide(256, angle))
    style = synthetic.stroke_style((96, 96), 0.0)
    res = stylize(scene, [Style(style)], cfg, cache_dir=cache)
    tex = final_texture(res.texture, res.used, (256, 256))
    m = tm.texels_per_pixel(render_fragments(scene.mesh, res.views, cache_dir=cache), (256, 256))
    mask = tm.chart_mask(scene.mesh, (256, 256))
    return tm.alignment_report(tex, mask, math.radians(angle), sigma=max(2.0, 2.0 * m))


@pytest.fixture(scope="module")
def runs(variant, tmp_path_factory):
    """Lazily computed short runs, shared by the tests below (each test adds the one it needs,
    so a sabotaged direction pipeline fails on the first run)."""
    cache = tmp_path_factory.mktemp("cache")
    done: dict = {}

    def get(method: str, angle: float, **over) -> dict:
        key = (method, angle, *sorted(over.items()))
        if key not in done:
            done[key] = plane_run(method, angle, cache, **over)
        return done[key]

    return get


def test_strokes_follow_the_guide(runs):
    a = runs("stylebrush", 45.0)
    assert abs(a["offset_deg"]) < TOL, a  # dominant orientation within TOL of the lines


def test_strokes_turn_with_the_guide(runs):
    a, b = runs("stylebrush", 45.0), runs("stylebrush", 135.0)
    assert abs(b["offset_deg"]) < TOL, b
    # in the guide's frame both runs are aligned, so their dominant orientations differ by 90°
    diff = abs(((b["dominant_deg"] - a["dominant_deg"]) % 180.0) - 90.0)
    assert diff < TURN_TOL, (a["dominant_deg"], b["dominant_deg"])


#: Bounds on the per-texel error and the coherence of both runs. Measured 25.3° / 24.8° and
#: 0.54 / 0.54; without the dictionary's stroke check (style_stroke_check = 0) 35.5° / 31.1° and
#: 0.27 / 0.37: the restricted search then picks the features whose strokes are off their set.
LOCAL_ERROR, MIN_COHERENCE = 29.0, 0.45


def test_strokes_are_locally_aligned(runs):
    for angle in (45.0, 135.0):
        a = runs("stylebrush", angle)
        assert a["error_deg"] < LOCAL_ERROR and a["coherence"] > MIN_COHERENCE, (angle, a)


def test_stylebrush_beats_undirected_nnfm(runs):
    a, n = runs("stylebrush", 45.0), runs("nnfm", 45.0)
    # the undirected baseline keeps the style's own 0° strokes: 45° off the guide
    assert a["error_deg"] < n["error_deg"] - 3, (a, n)
    assert abs(a["offset_deg"]) < abs(n["offset_deg"]) - 15, (a, n)


def test_the_orientation_term_aligns_the_strokes_further(runs):
    """The default loss (orientation term on) against the directional NNFM alone."""
    from sb_mitsuba.config import Config

    a, b = runs("stylebrush", 45.0), runs("stylebrush", 45.0, orient_weight=Config().orient_weight)
    assert b["error_deg"] < a["error_deg"] - 3 and b["coherence"] > a["coherence"], (a, b)
    assert abs(b["offset_deg"]) < TOL, b
