"""Fixed-seed golden run: the tiny preset on the bundled Spot scene gives the same texture bit for
bit as the reference recorded when the code was restructured (issue 10). A refactor that changes
any number in the pipeline (views, fragments, contour sets, dictionaries, colour matching, the
objective, Adam) changes the hash.

The reference values come from this repository's pinned CPU stack (x86_64, llvm_ad_rgb, torch
CPU) with ``renderer="fragments"`` (Mitsuba's differentiable render uses LLVM atomics and is
not bit-reproducible), ``search_precision="fp32"`` and ``vgg_precision="fp32"`` ("auto" picks
bf16 on CPUs with native bf16).
On another CPU family or library version the floats may legitimately differ; regenerate with
``python tests/test_reproducible.py`` on the unmodified code first, then compare.
"""

from __future__ import annotations

import hashlib
import sys

import numpy as np
import pytest

from sb_mitsuba.config import make_config
from sb_mitsuba.imageio import load_image
from sb_mitsuba.optimize import stylize
from sb_mitsuba.style import Style

STYLE = "scenes/styles/starry_night.jpg"

#: method → (sha256 of result.texture, sha256 of result.original), float32 C-order bytes.
#: Regenerated deliberately for the clean-texture defaults (issue 11: view_weight_cos = 0.3,
#: widen_guide, texel_density; the dictionary's cell labels), which change every method's result,
#: and again for the hypercolumns by resize matrices (issue 13), which change the NNFM methods'
#: features by float rounding only (the stylebrush texture moved by at most 1.0e-5); stylebrush
#: again for the style dictionary's stroke check (``style_stroke_check`` = 15°, issue 12), which
#: drops the features whose strokes do not run along their set (nnfm, tau = 180°, is
#: unchanged); all four again for the cosine decay of the learning rate over each scale
#: (issue 11: ``lr_end = 0.1``).
#: Recorded with torch's default threads on the 2-core CI machine (2): another thread count
#: changes the order of float reductions, and so the hashes (OMP_NUM_THREADS=1 fails them all).
#: This first set is of the Intel CPU with AVX-512 and AMX the project began on.
GOLDEN_AVX512 = {
    "gram": ("8e2804cd3119e2f8e59f96e46645bacb3bb0afc02f3e7c6513c871c9d244b7ad",
            "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
    "nnfm": ("de444ee8e341dbba4ca8de4e650431eb3685f63d9e24cf2741ea8c95ef9a1320",
            "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
    "stylebrush": ("2472b0cb17064696426bc59775dd6e79dc56ce8337d3cbaf7f392f86124d5bb7",
                  "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
    "wu2019": ("cb22cfbbf2090dfde2664b195181fc2d14743482bb475b1c1cf41fed90678fa5",
              "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
}
#: The same code on an AVX2 CPU without AVX-512 (AMD EPYC, 2 cores, 2 threads): torch's and
#: numpy's kernels take other SIMD paths there, so the float sums round differently. Recorded
#: on the unmodified code of the previous entry (commit 628e3ce); the originals are equal.
GOLDEN_AVX2 = {
    "gram": ("bebe1cdd18d278fb3184b3914baea2347482aac74a704642c8faeaff58b8afe7",
             "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
    "nnfm": ("5a10559a42a64c55d45859cbf374bbc822346527b841578adaca35194c436524",
             "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
    "stylebrush": ("ece537b4348f1fd6c89a26f28270d0748ad3a83b4ebb759616cf5c268c325f47",
                   "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
    "wu2019": ("c495509a3bdee03e489abe5cc1362f866ce69283d8e6539e7a31cde001b1087b",
               "851d9c381e1268989d3b1e76c564a904985a8a4e64f529945f56b878991cfe1c"),
}
#: CPU family (torch's SIMD capability) → method → hashes.
GOLDEN_BY_CPU = {"avx512": GOLDEN_AVX512, "avx2": GOLDEN_AVX2}
GOLDEN = GOLDEN_AVX512  # the method list


def cpu_family() -> str:
    """``avx512`` or ``avx2`` (or another of torch's CPU capabilities, lower-case)."""
    import torch

    cap = torch.backends.cpu.get_cpu_capability().lower()
    return "avx512" if cap.startswith("avx512") else cap


def sha(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a, np.float32)
    return hashlib.sha256(f"{a.shape}".encode() + a.tobytes()).hexdigest()


def golden_run(spot, method: str, cache_dir):
    cfg = make_config("tiny", method=method, renderer="fragments", search_precision="fp32",
                      vgg_precision="fp32")
    return stylize(spot, [Style(load_image(STYLE))], cfg, cache_dir=cache_dir, device="cpu")


#: stylebrush and wu2019 (a GramObjective subclass) run every objective path in CI; the other
#: two are the same code with other switches, kept for `pytest -m slow`.
CI_METHODS = ("stylebrush", "wu2019")


@pytest.mark.parametrize("method", [m if m in CI_METHODS else
                                    pytest.param(m, marks=pytest.mark.slow)
                                    for m in sorted(GOLDEN)])
def test_tiny_run_matches_the_golden_hash(spot, method, tmp_path):
    family = cpu_family()
    if family not in GOLDEN_BY_CPU:
        pytest.skip(f"no golden hashes recorded for a {family} CPU: record them with "
                    "`python tests/test_reproducible.py` on unmodified code")
    r = golden_run(spot, method, tmp_path)
    assert (sha(r.texture), sha(r.original)) == GOLDEN_BY_CPU[family][method]


if __name__ == "__main__":  # print the reference values of the code as it is now
    import tempfile
    from pathlib import Path

    from sb_mitsuba.scene import load_scene
    from sb_mitsuba.variant import choose_variant

    choose_variant("llvm_ad_rgb")
    scene = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "spot" / "spot.xml")
    for m in sys.argv[1:] or sorted(GOLDEN):
        with tempfile.TemporaryDirectory() as d:
            r = golden_run(scene, m, Path(d))
        print(f'    "{m}": ("{sha(r.texture)}",\n{" " * 8}"{sha(r.original)}"),')
