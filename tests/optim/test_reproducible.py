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
from sb_mitsuba.optim.optimize import stylize
from sb_mitsuba.scene.imageio import load_image
from sb_mitsuba.style.style import Style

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
#: AVX-512 CPUs differ among themselves (oneDNN picks its kernels and blockings by the CPU's
#: ISA extensions and caches), so their sets are keyed by vendor and family too. The Intel CPU
#: with AMX the project began on lost its set with the colour match of every texel (commit
#: ddc6e9c changed every hash) and skips the test until someone records it there.
GOLDEN_AVX512: dict[str, tuple[str, str]] = {}
#: AMD EPYC family 26 (Zen 5: AVX-512 with BF16, no AMX), 2 cores, 2 threads.
GOLDEN_AVX512_AMD_26 = {
    "gram": ("dc8a9e190d5ea39016b3c84af724fb93c1dcf75b3a7675b1a83567283a3cd453",
             "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
    "nnfm": ("67d8ece2e3f0acadd359f3b7048a7bb4a20b9a6d0bb2bbfb72ef619da5b2c4c4",
             "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
    "stylebrush": ("150bf0c8283430a02551dbe10c2bf247f7fc98487b582647cd5e26f4a35663fd",
                   "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
    "wu2019": ("10917b02995c8750a21f4933c1406ba4438cffa85aea3811c3283c98569b969d",
               "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
}
#: The AVX2 CPU without AVX-512 (AMD EPYC, 2 cores, 2 threads; torch's and numpy's kernels take
#: other SIMD paths than on AVX-512, so the float sums round differently), recorded again
#: when the fp32 VGG went channels-last (its convolutions sum in another order).
GOLDEN_AVX2 = {
    "gram": ("e6d0f6b182938ae3d2ed3dde5163bef5cffb328919fe311b545da7c2b73817ec",
             "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
    "nnfm": ("7bb7d25eff13160f100f8cee6f9df1165f0aed9ee4e95d6bbfbec063d15bc7a5",
             "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
    "stylebrush": ("e150ea0f4497a57ae9fda90630dceab43dfa7a9cf215cf131c1a1f66986ffcda",
                   "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
    "wu2019": ("653d2dba02153f3b0e7b28c6876a9378db4e594e217f2cbee4f26602e02fe497",
               "5f0b3917211e263d1216bda5335aea08205be563571d4fbbfb03cb43605241b3"),
}
#: CPU family (:func:`cpu_family`) → method → hashes.
GOLDEN_BY_CPU = {"avx512 GenuineIntel": GOLDEN_AVX512,
                 "avx512 AuthenticAMD 26": GOLDEN_AVX512_AMD_26, "avx2": GOLDEN_AVX2}
GOLDEN = GOLDEN_AVX2  # the method list


def cpu_family() -> str:
    """``avx2`` (or another of torch's CPU capabilities, lower-case), or for AVX-512 CPUs
    ``avx512 <vendor>`` with the CPU family for AMD (``avx512 AuthenticAMD 26``)."""
    import torch

    cap = torch.backends.cpu.get_cpu_capability().lower()
    if not cap.startswith("avx512"):
        return cap
    info = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                k, _, v = line.partition(":")
                info.setdefault(k.strip(), v.strip())
    except OSError:
        pass
    vendor = info.get("vendor_id", "unknown")
    return f"avx512 {vendor}" + (f" {info.get('cpu family', '?')}"
                                 if vendor == "AuthenticAMD" else "")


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
    if method not in GOLDEN_BY_CPU.get(family, {}):
        pytest.skip(f"no golden hashes recorded for a {family} CPU: record them with "
                    "`python tests/test_reproducible.py` on unmodified code")
    r = golden_run(spot, method, tmp_path)
    assert (sha(r.texture), sha(r.original)) == GOLDEN_BY_CPU[family][method]


if __name__ == "__main__":  # print the reference values of the code as it is now
    import tempfile
    from pathlib import Path

    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.scene import load_scene

    choose_variant("llvm_ad_rgb")
    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "spot" / "spot.xml")
    for m in sys.argv[1:] or sorted(GOLDEN):
        with tempfile.TemporaryDirectory() as d:
            r = golden_run(scene, m, Path(d))
        print(f'    "{m}": ("{sha(r.texture)}",\n{" " * 8}"{sha(r.original)}"),')
