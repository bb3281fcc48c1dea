"""Mitsuba variant selection and libLLVM discovery.

``cuda_ad_rgb`` is used when a CUDA device is usable, else ``llvm_ad_rgb``. Dr.Jit's LLVM
backend needs libLLVM >= 16: Debian 12's LLVM 14/15 abort the process with
"LLVM ERROR: Cannot select fmaximum" at the first kernel, so we look for a recent libLLVM
ourselves (:func:`find_libllvm`: ``DRJIT_LIBLLVM_PATH``, else the platform's usual places,
:data:`SEARCH`) and point ``DRJIT_LIBLLVM_PATH`` at it *before* Mitsuba is imported.

Owns the choice of Mitsuba variant and libLLVM discovery; it must not import Mitsuba
before libLLVM is located.
"""

from __future__ import annotations

import glob
import os
import re
import sys
from collections.abc import Mapping
from importlib import metadata

from ..errors import SetupError

MIN_LLVM = 16
#: Where libLLVM is looked for when ``DRJIT_LIBLLVM_PATH`` is unset, per ``sys.platform``
#: (glob patterns; on Windows the LLVM installer's LLVM-C.dll, whose name has no version).
SEARCH: dict[str, tuple[str, ...]] = {
    "linux": ("/usr/lib/*-linux-gnu/libLLVM*.so*", "/usr/lib/llvm-*/lib/libLLVM*.so*",
              "/usr/lib64/libLLVM*.so*", "/usr/lib/libLLVM*.so*", "/usr/local/lib/libLLVM*.so*",
              "/home/linuxbrew/.linuxbrew/opt/llvm/lib/libLLVM*.so*"),
    "darwin": ("/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
               "/opt/homebrew/opt/llvm@*/lib/libLLVM*.dylib",
               "/usr/local/opt/llvm/lib/libLLVM*.dylib",
               "/usr/local/opt/llvm@*/lib/libLLVM*.dylib"),
    "win32": ("C:/Program Files/LLVM/bin/LLVM-C.dll",
              "C:/Program Files (x86)/LLVM/bin/LLVM-C.dll"),
}
#: How to get a libLLVM >= 16, per platform (the SetupError's advice; docs/INSTALL.md).
INSTALL_HINTS = {
    "linux": "Linux: `sudo apt-get install libllvm19` (Debian/Ubuntu, or `make setup`), "
             "`sudo dnf install llvm-libs` (Fedora), `sudo pacman -S llvm-libs` (Arch)",
    "darwin": "macOS: `brew install llvm` (found in /opt/homebrew/opt/llvm/lib)",
    "win32": "Windows: the LLVM installer (`winget install LLVM.LLVM`, into "
             "C:\\Program Files\\LLVM)",
}
_SHARED = re.compile(r"\.(so(\.\d+)*|dylib|dll)$", re.I)
_active: str | None = None


def install_hint() -> str:
    """How to provide libLLVM on each platform (this one first) or by DRJIT_LIBLLVM_PATH."""
    plat = _platform()
    hints = [INSTALL_HINTS[plat]] if plat in INSTALL_HINTS else []
    hints += [h for p, h in INSTALL_HINTS.items() if p != plat]
    return (f"install a libLLVM >= {MIN_LLVM} -- {'; '.join(hints)} -- or set "
            "DRJIT_LIBLLVM_PATH to one (see docs/INSTALL.md)")


def _platform(platform: str | None = None) -> str:
    platform = platform or sys.platform
    return "linux" if platform.startswith("linux") else platform


def _llvm_major(path: str) -> int | None:
    """LLVM's major version from a library's name (libLLVM-19.so, libLLVM.so.19.1), else from
    its folders once links are resolved (/usr/lib/llvm-19/lib, Homebrew's Cellar/llvm/19.1.7,
    llvm@18); None when neither says (Windows' LLVM-C.dll)."""
    for p in (path, os.path.realpath(path)):
        name = os.path.basename(p)
        m = re.search(r"libLLVM[-.]?(\d+)", name) or re.search(r"libLLVM\.so\.(\d+)", name)
        if m:
            return int(m.group(1))
    for p in (os.path.realpath(path), path):
        found = re.findall(r"llvm(?:-|@|[/\\])(\d+)", os.path.dirname(p), re.I)
        if found:
            return int(found[-1])
    return None


def _under(root: str, pattern: str) -> str:
    if not root:
        return pattern
    return os.path.join(root, re.sub(r"^[A-Za-z]:", "", pattern).lstrip("/\\"))


def find_libllvm(environ: Mapping[str, str] | None = None, platform: str | None = None,
                 root: str | os.PathLike = "") -> str | None:
    """Return the path of the newest libLLVM >= 16 on this machine, or None.

    ``DRJIT_LIBLLVM_PATH`` (in ``environ``, default ``os.environ``) wins when it names an
    existing file of a recent enough (or unknown) version; else the newest library in the
    :data:`SEARCH` places of ``platform`` (default ``sys.platform``), one whose version cannot
    be told from its path only when none can. ``root`` prefixes those places (tests).
    Reads only the file system: imports nothing.
    """
    environ = os.environ if environ is None else environ
    env = environ.get("DRJIT_LIBLLVM_PATH")
    if env and os.path.exists(env):
        major = _llvm_major(env)
        if major is None or major >= MIN_LLVM:
            return env
    best: tuple[int, str] | None = None
    for pattern in SEARCH.get(_platform(platform), ()):
        for path in sorted(glob.glob(_under(os.fspath(root), pattern))):
            if not _SHARED.search(path) or not os.path.isfile(path):
                continue
            major = _llvm_major(path)
            rank = 0 if major is None else major  # unknown: only when nothing else is there
            if (major is None or major >= MIN_LLVM) and (best is None or rank > best[0]):
                best = (rank, path)
    return best[1] if best else None


def setup_line() -> str:
    """The pinned dependencies' versions and the libLLVM found, on one line (imports none of
    them): what ``stylebrush --version`` prints after the package's version."""
    parts = []
    for dist in ("mitsuba", "drjit", "torch"):
        try:
            parts.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{dist} missing")
    return ", ".join(parts) + f"; libLLVM: {find_libllvm() or 'not found'}"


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
        raise SetupError(f"Mitsuba variant {variant} needs libLLVM >= {MIN_LLVM}, and none was "
                         f"found: {install_hint()}")
    if variant.startswith("cuda") and not cuda_available():
        raise SetupError(
            f"variant {variant} needs a CUDA device and none is usable; use --variant llvm_ad_rgb"
        )
    mi.set_variant(variant)
    if variant.startswith("llvm"):
        import drjit as dr  # local: as mitsuba

        if not dr.has_backend(dr.JitBackend.LLVM):  # the library found does not load
            raise SetupError(f"Dr.Jit's LLVM backend did not start with {libllvm}: "
                             f"{install_hint()}")
    _active = variant
    return variant


def torch_device() -> str:
    """The torch device matching the active variant (``"cuda"`` or ``"cpu"``)."""
    import torch  # local: variant.py stays importable without torch (setup checks)

    v = _active or choose_variant()
    return "cuda" if v.startswith("cuda") and torch.cuda.is_available() else "cpu"
