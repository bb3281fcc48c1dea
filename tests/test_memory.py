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
