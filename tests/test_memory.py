"""Peak RSS per phase (memory.py)."""

import numpy as np

from sb_mitsuba.memory import peak_rss_mib, reset_peak, take_peak


def test_the_peak_of_a_phase_sees_its_allocation_and_resets():
    take_peak()
    base = peak_rss_mib()
    a = np.ones(256 * 2**20 // 8)  # 256 MiB, touched
    del a
    peak = take_peak()
    assert peak >= base + 200
    if reset_peak():  # Linux: the next phase starts from the current RSS again
        assert peak_rss_mib() < peak - 150


def test_released_heap_pages_leave_the_rss():
    """Many small freed blocks stay in glibc's heap (RSS) until release_free_memory()."""
    import sys

    from sb_mitsuba.memory import release_free_memory

    def rss() -> float:
        for line in open("/proc/self/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        return 0.0

    if not sys.platform.startswith("linux"):
        return
    release_free_memory()
    base = rss()
    blocks = [bytearray(64 * 1024 - 64) for _ in range(4096)]  # 256 MiB under the mmap size
    keep = blocks[-1]  # the heap's top block stays live: free() alone cannot shrink the heap
    del blocks
    held = rss()
    assert held > base + 200, (base, held)
    assert release_free_memory()
    assert rss() < held - 200, (held, rss())
    del keep
