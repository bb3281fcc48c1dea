"""``import sb_mitsuba`` sets torch's OpenMP workers to a short spin before torch loads, and keeps
a wait policy or spin count the user set (sb_mitsuba/__init__.py says why)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CODE = ("import os, sb_mitsuba; "
        "print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'))")


@pytest.mark.parametrize("given,expected", [
    ({}, "None 10000"),
    ({"OMP_WAIT_POLICY": "PASSIVE"}, "PASSIVE None"),
    ({"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE None"),
    ({"GOMP_SPINCOUNT": "300000"}, "None 300000"),
])
def test_a_short_spin_unless_the_user_chose(given, expected):
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    p = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                       env={**env, **given}, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[-2] == expected
