"""Mitsuba variant selection and libLLVM discovery.

``cuda_ad_rgb`` is used when a CUDA device is usable, else ``llvm_ad_rgb``. Dr.Jit's LLVM
backend needs libLLVM >= 16: Debian 12's LLVM 14/15 abort the process with
"LLVM ERROR: Cannot select fmaximum" at the first kernel, so we look for a recent libLLVM
ourselves and point ``DRJIT_LIBLLVM_PATH`` at it *before* Mitsuba is imported.

Owns the choice of Mitsuba variant and libLLVM discovery; it must not import Mitsuba
before libLLVM is located.
"""

from __future__ import annotations

import glob
import os
import re

from ..errors import SetupError

MIN_LLVM = 16
_SEARCH = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)
_INSTALL_HINT = (
    "install a recent libLLVM (Debian/Ubuntu: `apt-get install -y libllvm19`, or run `make setup`) "
    "or set DRJIT_LIBLLVM_PATH to a libLLVM >= 16 shared library"
)
_active: str | None = None


def _llvm_major(path: str) -> int | None:
    m = re.search(r"libLLVM[-.]?(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    real = os.path.realpath(path)
    m = re.search(r"libLLVM[-.]?(\d+)", os.path.basename(real))
    return int(m.group(1)) if m else None


def find_libllvm() -> str | None:
    """Return the path of the newest libLLVM >= 16 on this machine, or None.

    ``DRJIT_LIBLLVM_PATH`` wins when it names an existing file of a recent enough version.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env and os.path.exists(env):
        major = _llvm_major(env)
        if major is None or major >= MIN_LLVM:
            return env
    best: tuple[int, str] | None = None
    for pattern in _SEARCH:
        for path in glob.glob(pattern):
            major = _llvm_major(path)
            if major is not None and major >= MIN_LLVM and (best is None or major > best[0]):
                best = (major, path)
    return best[1] if best else None


def cuda_available() -> bool:
    """True when a CUDA device is usable by Dr.Jit (checked without initialising LLVM)."""
    try:
        import drjit as dr  # local: importing Dr.Jit needs libLLVM located first

        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


def choose_variant(variant: str | None = None) -> str:
    """Pick and activate a Mitsuba variant; returns its name.

    Args:
        variant: ``None``/``"auto"`` (CUDA if usable, else LLVM), or an explicit variant such
            as ``"llvm_ad_rgb"``, ``"cuda_ad_rgb"`` or ``"scalar_rgb"``.

    Raises:
        SetupError: libLLVM >= 16 is missing for an LLVM variant, or the variant is unknown.
    """
    global _active
    if variant in (None, "", "auto"):
        if _active is not None:
            return _active
    libllvm = find_libllvm()
    if libllvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = libllvm
    import mitsuba as mi  # local: after DRJIT_LIBLLVM_PATH is set above

    if variant in (None, "", "auto"):
        variant = "cuda_ad_rgb" if cuda_available() else "llvm_ad_rgb"
    if variant not in mi.variants():
        raise SetupError(
            f"unknown Mitsuba variant {variant!r}; this build has: {', '.join(mi.variants())}"
        )
    if variant.startswith("llvm") and libllvm is None:
        raise SetupError(f"Mitsuba variant {variant} needs libLLVM >= {MIN_LLVM}: {_INSTALL_HINT}")
    if variant.startswith("cuda") and not cuda_available():
        raise SetupError(
            f"variant {variant} needs a CUDA device and none is usable; use --variant llvm_ad_rgb"
        )
    mi.set_variant(variant)
    _active = variant
    return variant


def torch_device() -> str:
    """The torch device matching the active variant (``"cuda"`` or ``"cpu"``)."""
    import torch  # local: variant.py stays importable without torch (setup checks)

    v = _active or choose_variant()
    return "cuda" if v.startswith("cuda") and torch.cuda.is_available() else "cpu"
