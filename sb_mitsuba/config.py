"""One source of configuration: :class:`Config` holds every parameter with the paper's defaults.

The CLI is generated from the dataclass fields (their ``metadata["help"]``); presets are
named overrides of it; a TOML file can set any field and the effective config is written
back into each run's output folder.

Owns the parameters, their defaults and range checks; it must not import any other
module of the package except errors.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import tomli_w
import tomllib

from .errors import InputError


def n_angle_sets(tau: float) -> int:
    """Number of angle sets 180/τ: the one check that τ (degrees) is positive and divides 180.

    Raises:
        InputError: otherwise (a ``ValueError``).
    """
    n = 180.0 / tau if tau > 0 else 0.0
    if not 0 < tau <= 180 or abs(n - round(n)) > 1e-6:
        raise InputError(f"tau = {tau} must be a positive angle in degrees that divides 180 "
                         "(e.g. 5, 10, 45, 180)")
    return int(round(n))


def _f(default: Any, help: str, choices: tuple | None = None) -> Any:
    meta = {"help": help}
    if choices:
        meta["choices"] = choices
    return field(default=default, metadata=meta)


@dataclass
class Config:
    """Parameters of a stylization run. Defaults are the paper's (§3, "Implementation Details")."""

    # --- method -------------------------------------------------------------------------
    method: str = _f("stylebrush", "loss: directional NNFM (stylebrush), undirected NNFM (nnfm), "
                     "Gatys Gram + content (gram), or Wu et al. 2019 (wu2019)",
                     ("stylebrush", "nnfm", "gram", "wu2019"))
    # --- views and rendering -----------------------------------------------------------
    n_views: int = _f(250, "viewpoints on the Fibonacci sphere")
    render_size: int = _f(0, "render resolution in pixels; 0 = 512, or 1024 for elongated objects")
    renderer: str = _f("mitsuba", "how the texture is rendered during optimization: Mitsuba's "
                       "antialiased differentiable render via dr.wrap (the design's path), or "
                       "the precomputed fragment lookup (bit-reproducible; docs/PERFORMANCE.md)",
                       ("mitsuba", "fragments"))
    spp: int = _f(0, "samples per pixel of the Mitsuba differentiable render (renderer=mitsuba); "
                  "0 = from the texel density: ceil(texels per pixel side)², 4 to 16")
    supersample: int = _f(1, "k: the fragment renderer of the optimization looks the texture "
                          "up at k x k sub-pixel fragments per pixel and averages them "
                          "(fractional coverage at the silhouette), the footprint of Mitsuba's "
                          "render with a k x k stratified sampler, still bit-reproducible; "
                          "costs k^2 the fragment memory and lookups (docs/DESIGN.md); "
                          "1 = one tap at the pixel centre (renderer=fragments only)")
    views_per_iter: int = _f(1, "views rendered per optimization step")
    view_crop: int = _f(0, "draw each view window wider or taller than this many pixels as a "
                        "part of this size around a random pixel of the object (0: whole "
                        "windows)")
    texture_size: int = _f(2048, "texture resolution optimized at the finest scale; 0 = input's")
    texel_density: bool = _f(True, "optimize at the texel density the views resolve (at most "
                             "texture_size; about one texel per rendered pixel), then upsample "
                             "to the output: no texel speckle (docs/DESIGN.md)")
    density_quantile: float = _f(0.5, "texel_density's density: this quantile of the views' "
                                 "pixels' texels per pixel side; lower gives a larger optimized "
                                 "texture (0.25: texel noise +15-37 %, SWD relu4_1 -3 %, the 4x "
                                 "close-ups 3-7 % further from the painting; docs/DESIGN.md)")
    view_weight_cos: float = _f(0.3, "angle-aware views: each pixel's gradient is weighted by "
                                "how squarely it sees the surface (footprint cosine); pixels "
                                "below this cosine get none; 0 = off")
    widen_guide: bool = _f(True, "widen the guidance lines to a pixel's footprint before the "
                           "contour fields, so thin lines do not alias (docs/DESIGN.md)")
    # Departure from the paper (off by default): the contour field from the guidance texture
    # itself, carried into each view through the fragments' UV Jacobian (guidance.py).
    guide_space: str = _f("view", "where the contour field is computed: view = the guidance "
                          "rendered per view (the paper's); texture = once on the guidance "
                          "texture, then mapped into each view (no aliasing of lines finer "
                          "than the views resolve; docs/DESIGN.md)", ("view", "texture"))
    # --- style dictionary ----------------------------------------------------------------
    tau: float = _f(5.0, "angle-set tolerance in degrees (must divide 180)")
    style_etf_radius: int = _f(10, "ETF kernel radius for style images")
    style_etf_iterations: int = _f(10, "ETF iterations for style images")
    style_stroke_check: float = _f(15.0, "keep only the style features whose strokes (local "
                                   "structure tensor) run within this many degrees of their "
                                   "ETF angle set; 0 = keep all (the paper); see "
                                   "docs/DESIGN.md")
    style_min_contrast: float = _f(-1.0, "take the style (colours and features) only from "
                                   "its textured part, where the local luma std (9x9 px) is "
                                   "at least this: a partial style; -1 = auto: 0.03 where "
                                   "flat ground (std below 0.03) covers 15 % of the painting "
                                   "or more (The Great Wave's sky and paper) and no "
                                   "style-image mask is given, else the whole painting; 0 = "
                                   "whole painting (the paper); see "
                                   "docs/DESIGN.md")
    # Departure from the paper (every rotation): every other rotation gave the same held-out
    # alignment and style distance at preview and at paper, with half the dictionary to build
    # and search (docs/DESIGN.md "Rotations").
    style_rotation_step: int = _f(2, "the style is rotated in steps of this many τ for the "
                                  "dictionary (1 = every angle set, the paper's); 2 builds it "
                                  "in half the time, each set holding the features of half the "
                                  "style's pixels (docs/DESIGN.md)")
    feature_downsample: int = _f(4, "feature maps are resized to W/d x H/d")
    # Departure from the paper (which draws each view at one scale): with one fixed scale per
    # view the nearest-neighbour matches pack the painting's dabs about one receptive field
    # apart, a lattice of dots in flat regions; zooming each draw's render by a random factor
    # before VGG loosens it (docs/notes/2026-12-22-scale-jitter.md).
    scale_jitter: float = _f(0.2, "stylebrush and nnfm: VGG sees each draw's render zoomed by "
                             "e^u about its centre, u uniform in [-a, a] drawn per (seed, step, "
                             "view), each loss cell read where the zoom moved it, against a "
                             "lattice of dots in flat regions (docs/DESIGN.md); 0 = off, the "
                             "paper's")
    search_precision: str = _f("auto", "nearest-neighbour search precision: auto = bf16 on CPU, "
                               "fp16 on GPU, both re-ranked in fp32 (same neighbours as fp32)",
                               ("auto", "fp32", "bf16", "fp16"))
    search_dims: int = _f(128, "nearest-neighbour search in this many principal axes of the "
                          "style features, the best 16 candidates then re-scored in all "
                          "channels (the same neighbours, measured; 0 = all channels; "
                          "docs/PERFORMANCE.md)")
    vgg_precision: str = _f("auto", "precision of the VGG features of renders and style "
                            "dictionaries: auto = bf16 on CPUs with native bf16 (AMX / "
                            "AVX512-BF16) and on CUDA GPUs that have it, fp32 elsewhere "
                            "(docs/PERFORMANCE.md)", ("auto", "fp32", "bf16"))
    style_size: int = _f(512, "style images are downscaled so the long side is at most this")
    style_upscale: bool = _f(False, "also enlarge a style image whose long side is below "
                             "style_size to it (bilinear): with a render_size above the "
                             "preset's, the strokes keep their size on the object")
    # --- guidance ------------------------------------------------------------------------
    contour_etf_radius: int = _f(5, "ETF kernel radius for the screen-space contour field")
    contour_etf_iterations: int = _f(5, "ETF iterations for the screen-space contour field")
    # --- optimization --------------------------------------------------------------------
    # Departure: the paper runs 1000 steps a scale at 0.01. 150 steps at 4× the rate, with the
    # orientation term at 0.45, reach its held-out alignment with a lower style distance in 7.5
    # minutes cold on 2 AVX2 cores; the 2× close-ups are further from the painting
    # (docs/PERFORMANCE.md "Steps a scale").
    lr: float = _f(0.04, "Adam learning rate (the paper's: 0.01)")
    # Departure from the paper's constant rate: texel-scale patterns that one bilinear tap per
    # pixel barely shows the loss random-walk under Adam's normalised steps, so the speckle grows
    # like lr·√steps (texel noise 1.98x the painting's at --preset preview, 1.41x with this
    # decay; alignment and SWD as before: docs/DESIGN.md §7 optim).
    lr_end: float = _f(0.1, "learning rate at the last step of each scale, as a fraction of lr "
                       "(cosine decay from lr), against texel speckle (docs/DESIGN.md); "
                       "1 = constant, the paper's")
    grad_sigma: float = _f(0.0, "blur the texture's gradient by a Gaussian of this many texels "
                           "before each Adam step: cleaner texels at the cost of style distance "
                           "(docs/DESIGN.md); 0 = off, the paper's")
    # Departure from the paper (whose texels take Adam's steps as they are): the speckle the
    # optimizer leaves is about the same whatever the style, so a smooth painting's result was
    # several times noisier than the painting (4.3x for The Scream); each step is blurred by a σ
    # set from the style's own texel noise (pyramid.auto_step_sigma; docs/DESIGN.md).
    step_sigma: float = _f(-1.0, "blur each Adam step of the texture by a Gaussian of this many "
                           "texels, against texel speckle (docs/DESIGN.md); -1 = auto, per "
                           "scale from the style image's own texel noise (0 for a painting as "
                           "noisy as the speckle, about 0.9 for the smoothest bundled one), at "
                           "least 0.62 x its enlargement where style_upscale enlarges it; "
                           "0 = off, the paper's")
    # Departure from the paper (whose texels take Adam's steps as they are): a texel that few
    # views reach takes, in proportion, its neighbourhood's mean step (pyramid.step_confidence,
    # docs/DESIGN.md §7 optim).
    confident_views: float = _f(8.0, "a texel that fewer views than this reach (averaged over "
                                "its neighbourhood) takes in proportion a step blurred over "
                                "2 texels instead of its own, against stipple in rarely seen "
                                "regions (docs/DESIGN.md); 0 = off, the paper's")
    # Departure from the paper: a texel is blurred over its own footprint where the views
    # resolve its chart coarser than the texture (footprint.best_footprint, docs/DESIGN.md
    # "Magnified charts").
    footprint_blur: float = _f(0.35, "blur each texel's step by at least this many times its "
                               "footprint (texels per pixel side at the view that sees it "
                               "best), against stipple on charts drawn larger than the views "
                               "resolve them (docs/DESIGN.md); 0 = off, the paper's")
    # Off by default: on a chart drawn larger than the views resolve it (bob's head) Adam's
    # steps, blurred over the footprint, leave it near its colour-matched start; with each
    # step scaled by the footprint it takes the painting's colours, but the close-ups measure
    # further from the painting
    # (precompute.rare_texel_blurs, docs/DESIGN.md "Footprint gain").
    footprint_gain: float = _f(1.0, "scale each texel's step by its footprint (texels per pixel "
                               "side at the view that sees it best), up to this factor, so that "
                               "a magnified chart moves as fast as the others (docs/DESIGN.md); "
                               "1 = off, the paper's")
    optimizer: str = _f("adam", "adam on the texels, or adam on a Laplacian pyramid of the "
                        "texture (pyramid)", ("adam", "pyramid"))
    iterations: int = _f(150, "Adam iterations per scale (the paper's: 1000)")
    scales: int = _f(2, "multiscale steps (each halves the resolution of the one after it)")
    beta: float = _f(0.25, "blend weight of the colour-matched original between scales")
    tv_weight: float = _f(2e-5, "weight λ of the total-variation loss")
    # Departure from the paper: nothing there ties the two copies of an island border, and the
    # result showed them as a line where the colour changes (seams.py; docs/DESIGN.md §7 optim).
    seam_weight: float = _f(1.0, "weight of the seam term: the squared colour difference of "
                            "the texture's two sides of every UV seam, so that a seam does "
                            "not show as a line (docs/DESIGN.md); 0 = off, the paper's")
    content_weight: float = _f(1.0, "content-loss weight (gram and wu2019 only)")
    direction_weight: float = _f(1.0, "directional-loss weight (wu2019 only)")
    # Departure from the paper: wu2019's orientation term added to stylebrush's directional
    # NNFM (objectives.direction_term), on the render pooled 2×2 (orient_block). The
    # restricted search alone lets a weakly oriented match stand; without the term the held-out
    # alignment on spot × The Great Wave is 17.7° against 10.0° (docs/DESIGN.md §7 optim).
    # 0.45 at the paper's settings: with 150 steps a scale 0.3 left spot × The Starry Night
    # 0.3° less aligned than the paper's 1000 (docs/PERFORMANCE.md "Steps a scale").
    orient_weight: float = _f(0.45, "stylebrush only: weight of an orientation term (the "
                              "structure tensor of the render, on orient_block blocks, "
                              "against the guide's angle sets); 0 = off, the paper's")
    # On the pixels themselves the term drew a fine hatching along the guide: spot × The Great
    # Wave's periodicity was 3.6× the painting's, 1.7× on 2×2 blocks, at the same held-out
    # alignment (+0.3°) (docs/notes/2026-12-24-periodicity-causes.md).
    orient_block: int = _f(2, "stylebrush only: the orientation term reads the render's luma "
                           "averaged over blocks of this many pixels a side")
    orient_sigma: float = _f(0.0, "stylebrush only: the orientation term's structure-tensor "
                             "sigma in rendered pixels; 0 = feature_downsample")
    init: str = _f("content", "initial texture", ("content", "random"))
    color_match: bool = _f(True, "match texture colours to the style before optimizing")
    seed: int = _f(0, "random seed (views, random init)")
    # --- touch-ups (stylebrush touchup: optim/touchup.py) ----------------------------------
    # Departure from a touch-up that redoes the run's whole pyramid: at about the same cost the
    # finest scale alone at 0.75 of the steps came within 0.5 degrees of a full rerun's
    # alignment on 5 % and 16 % regions (3 seeds), both scales at 0.5 2.6 and 0.7 degrees
    # behind (docs/notes/2026-12-24-contour-box.md).
    touchup_scales: int = _f(1, "a touch-up runs the finest this many scales of the run's")
    touchup_steps: float = _f(0.75, "a touch-up runs this share of the iterations at each "
                              "scale, warm-started from the previous result")
    # Departure from drawing whole windows: on regions of 16 % and 21 % of the chart, parts
    # were 26-35 % faster; centred on the changed texels, as well aligned as whole windows on
    # a 5 % region and 1.0-1.5 degrees from a full rerun (docs/notes/2026-12-25-part-centres.md).
    touchup_crop: int = _f(128, "a touch-up draws each view window wider or taller than this "
                           "many pixels as a part of this size around a random pixel that "
                           "sees a changed texel (0: whole windows)")
    touchup_band: float = _f(0.5, "a touch-up blends its texels into the untouched texture "
                             "across a band this many times the loss's reach wide")
    # --- outputs -------------------------------------------------------------------------
    preview_spp: int = _f(64, "samples per pixel of the path-traced previews")
    preview_size: int = _f(384, "resolution of the path-traced previews")
    checkpoint_every: int = _f(50, "iterations between checkpoints")

    def validate(self) -> Config:
        """Check ranges; raises :class:`InputError` naming the field, the value and the fix."""

        def bad(name: str, expected: str) -> None:
            raise InputError(
                f"config: {name} = {getattr(self, name)!r} is out of range; expected {expected}"
            )

        for f in fields(self):
            val, typ = getattr(self, f.name), str(f.type)
            ok = {"bool": isinstance(val, bool),
                  "int": isinstance(val, int) and not isinstance(val, bool),
                  "float": isinstance(val, (int, float)) and not isinstance(val, bool),
                  "str": isinstance(val, str)}.get(typ, True)
            if not ok:
                expected = {"bool": "true or false", "int": "an integer", "float": "a number",
                            "str": "a string"}[typ]
                raise InputError(f"config: {f.name} = {val!r} has the wrong type; expected "
                                 f"{expected}")
        for f in fields(self):
            choices = f.metadata.get("choices")
            if choices and getattr(self, f.name) not in choices:
                bad(f.name, "one of " + ", ".join(choices))
        try:
            n_angle_sets(self.tau)
        except InputError:
            bad("tau", "a positive angle in degrees that divides 180 (e.g. 5, 10, 45, 180)")
        if self.style_rotation_step < 1 or self.n_sets % self.style_rotation_step:
            bad("style_rotation_step", f"an integer >= 1 that divides 180/tau = {self.n_sets}")
        for name in ("n_views", "style_etf_radius", "contour_etf_radius", "feature_downsample",
                     "style_size", "scales", "views_per_iter", "preview_spp",
                     "preview_size", "checkpoint_every", "touchup_scales", "orient_block"):
            if getattr(self, name) < 1:
                bad(name, "an integer >= 1")
        for name in ("iterations", "style_etf_iterations", "contour_etf_iterations",
                     "render_size", "texture_size", "search_dims", "spp"):
            if getattr(self, name) < 0:
                bad(name, "an integer >= 0")
        if not 0 < self.density_quantile < 1:
            bad("density_quantile", "a quantile in (0, 1)")
        if not 0 < self.touchup_steps <= 1:
            bad("touchup_steps", "a share of the iterations in (0, 1]")
        for name in ("view_crop", "touchup_crop"):
            if getattr(self, name) and getattr(self, name) < 64:
                bad(name, "0 (whole windows) or at least 64 pixels (over twice VGG's reach)")
        if self.touchup_band < 0:
            bad("touchup_band", "a width >= 0 (in reaches of the loss)")
        if not 1 <= self.supersample <= 8:
            bad("supersample", "an integer in [1, 8] sub-pixels per pixel side (1 = off)")
        if self.supersample > 1 and self.renderer != "fragments":
            raise InputError(f"config: supersample = {self.supersample} applies to "
                             f"renderer = 'fragments', got renderer = {self.renderer!r}; "
                             "Mitsuba's render antialiases with spp instead")
        if self.render_size and self.render_size < 32:
            bad("render_size", "0 (auto) or >= 32 pixels")
        if self.texture_size and self.texture_size < 16:
            bad("texture_size", "0 (input's) or >= 16 texels")
        if not self.lr > 0:
            bad("lr", "a learning rate > 0")
        if not 0 <= self.lr_end <= 1:
            bad("lr_end", "a fraction of lr in [0, 1] (1 = constant)")
        if not 0 <= self.beta <= 1:
            bad("beta", "a blend weight in [0, 1]")
        if not (0 <= self.style_min_contrast < 0.5 or self.style_min_contrast == -1):
            bad("style_min_contrast", "a luma standard deviation in [0, 0.5) (0 = off) or "
                "-1 (auto)")
        if not 0 <= self.style_stroke_check <= 90:
            bad("style_stroke_check", "an angle in degrees in [0, 90] (0 = off)")
        if not 0 <= self.view_weight_cos < 1:
            bad("view_weight_cos", "a cosine in [0, 1) (0 = off)")
        for name in ("tv_weight", "seam_weight", "content_weight", "direction_weight",
                     "orient_weight", "grad_sigma", "orient_sigma"):
            if getattr(self, name) < 0:
                bad(name, "a weight >= 0")
        if not self.footprint_blur >= 0:
            bad("footprint_blur", "a multiple of the footprint >= 0 (0 = off)")
        if not self.footprint_gain >= 1:
            bad("footprint_gain", "a factor >= 1 (1 = off)")
        if not 0 <= self.scale_jitter <= 0.7:
            bad("scale_jitter", "a log-scale amplitude in [0, 0.7] (0 = off; 0.2 = ±22 %)")
        if not self.confident_views >= 0:
            bad("confident_views", "a number of views >= 0 (0 = off)")
        if not (self.step_sigma >= 0 or self.step_sigma == -1):
            bad("step_sigma", "a blur in texels >= 0 (0 = off) or -1 (auto)")
        return self

    @property
    def n_sets(self) -> int:
        """Number of angle sets, 180/τ."""
        return n_angle_sets(self.tau)

    def replace(self, **kw: Any) -> Config:
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """The config as TOML text (every field; strings escaped), readable by :meth:`from_toml`."""
        return tomli_w.dumps(self.to_dict())

    @classmethod
    def from_toml(cls, path: str | Path) -> dict[str, Any]:
        """Read overrides from a TOML file (unknown keys are an error)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise InputError(f"config file {path} does not exist") from None
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"config file {path} is not valid TOML: {e}") from None
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"config file {path}: unknown keys {unknown}; known: {sorted(known)}")
        return data


#: Named overrides of the paper's defaults.
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's settings (2048² texture, 250 views at 512²), at 2 × 150 steps and lr 0.04,
    # with the orientation term at 0.45 and every other rotation of the style.
    "paper": {},
    # CPU-friendly: the bundled demo finishes in minutes on a 2-core laptop. 100 steps a scale at
    # twice the paper's rate reach the held-out quality of 2 × 200 steps at 0.01 in half the
    # steps (docs/PERFORMANCE.md "Time to quality").
    "preview": {
        "orient_weight": 0.3,
        "n_views": 64,
        "render_size": 256,
        "texture_size": 1024,
        "iterations": 100,
        "lr": 0.02,
        "style_size": 384,
        "feature_downsample": 4,
        "preview_spp": 32,
        "preview_size": 320,
    },
    # For tests: seconds, not minutes. The fragment renderer: bit-reproducible (golden hashes,
    # resume equals an uninterrupted run) and no Dr.Jit kernel compile per process; the Mitsuba
    # render in the loop has its own tests (test_render.py, test_optimize.py).
    "tiny": {
        "renderer": "fragments",
        "step_sigma": 0.0,  # the golden hashes and the noise/direction tests' recorded runs
        "seam_weight": 0.0,  # (as step_sigma)
        "orient_weight": 0.0,  # (as step_sigma)
        "confident_views": 0.0,  # (as step_sigma)
        "footprint_blur": 0.0,  # (as step_sigma)
        "scale_jitter": 0.0,  # (as step_sigma)
        "style_rotation_step": 1,  # (as step_sigma)
        "n_views": 8,
        "render_size": 96,
        "texture_size": 128,
        "iterations": 6,
        "scales": 2,
        "style_size": 96,
        "style_etf_radius": 3,
        "style_etf_iterations": 2,
        "contour_etf_radius": 2,
        "contour_etf_iterations": 2,
        "tau": 15.0,
        "lr": 0.01,  # (as step_sigma)
        "preview_spp": 4,
        "preview_size": 64,
        "checkpoint_every": 2,
    },
}

# `preview` with the texture supervised at its own density: the views at 608² see spot's 1024²
# texture at about one texel per pixel side (preview's 256²: 2.4), the painting magnified as
# much (bilinear, above its own size), the orientation term's blocks and σ widened to match
# and the step blur of an enlarged painting (pyramid.ENLARGED_STEP); the input texture's own size
# (bob's 2048², not 1024²). Closer to the painting up close, 4× the time of a 130-step preview
# (docs/notes/2026-12-24-detail-preset.md, docs/notes/2026-12-25-hires-painting.md).
PRESETS["detail"] = {**PRESETS["preview"], "texture_size": 0, "render_size": 608,
                     "style_size": 912, "style_upscale": True,
                     "orient_block": 8, "orient_sigma": 19.0,
                     "iterations": 130, "lr": 0.015}  # the schedule it was measured with


def scale_factors(scales: int) -> list[float]:
    """Downsampling ratio of each scale, coarse to fine: 2 scales → [0.5, 1.0]."""
    return [0.5 ** (scales - 1 - s) for s in range(scales)]


def make_config(preset: str = "paper", **overrides: Any) -> Config:
    """The config of a named preset with overrides applied, validated."""
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    known = {f.name for f in fields(Config)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise InputError(f"unknown config fields {unknown}")
    return Config(**{**PRESETS[preset], **overrides}).validate()
