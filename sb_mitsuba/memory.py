"""Peak resident memory per phase, for run.json and docs/PERFORMANCE.md.

Linux keeps the process's high-water mark (``VmHWM`` in /proc/self/status) and resets it when
"5" is written to /proc/self/clear_refs, so :func:`take_peak` gives the peak of the phase that
just ended. Elsewhere (or where clear_refs is not writable) it falls back to the lifetime peak
(``getrusage``), which only ever grows.

Owns the memory readings; it must not know about phases' content.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import resource
import sys
from pathlib import Path

_STATUS = Path("/proc/self/status")
_CLEAR = Path("/proc/self/clear_refs")


def peak_rss_mib() -> float:
    """Peak resident set size since the last reset (or since the start), MiB."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / (2**20 if sys.platform == "darwin" else 1024.0)  # bytes on macOS


def reset_peak() -> bool:
    """Start a new high-water mark at the current RSS; False where the OS does not allow it."""
    try:
        _CLEAR.write_text("5")
        return True
    except OSError:
        return False


def release_free_memory() -> bool:
    """Return the C heap's free pages to the OS (glibc ``malloc_trim``); False elsewhere.

    Large tensors freed by a phase (the contour fields' ETF, a dictionary build's rotations)
    stay in glibc's heap and count in the RSS until trimmed: on the paper preset that was
    ~1 GiB carried from the contour fields into the dictionary build, and 0.6 GiB after it.
    """
    global _LIBC
    if _LIBC is None:
        name = ctypes.util.find_library("c")
        try:
            _LIBC = ctypes.CDLL(name) if name else False
            _LIBC.malloc_trim  # noqa: B018  (absent outside glibc)
        except (OSError, AttributeError):
            _LIBC = False
    if not _LIBC:
        return False
    _LIBC.malloc_trim(0)
    return True


_LIBC = None


def take_peak() -> float:
    """The peak RSS (MiB) of the phase that just ended; then free the heap's unused pages
    (:func:`release_free_memory`) and start the next phase's peak from what is live."""
    peak = peak_rss_mib()
    release_free_memory()
    reset_peak()
    return round(peak, 1)
