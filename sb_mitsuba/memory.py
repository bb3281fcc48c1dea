"""Peak resident memory per phase, for run.json and docs/PERFORMANCE.md.

Linux keeps the process's high-water mark (``VmHWM`` in /proc/self/status) and resets it when
"5" is written to /proc/self/clear_refs, so :func:`take_peak` gives the peak of the phase that
just ended. Elsewhere (or where clear_refs is not writable) it falls back to the lifetime peak
(``getrusage``), which only ever grows.

Owns the memory readings; it must not know about phases' content.
"""

from __future__ import annotations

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


def take_peak() -> float:
    """The peak RSS (MiB) of the phase that just ended, and start the next phase's."""
    peak = peak_rss_mib()
    reset_peak()
    return round(peak, 1)
