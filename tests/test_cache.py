"""Tests of sb_mitsuba.cache: atomic writes leave no partial file, checked files detect
every kind of damage, and the savers round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sb_mitsuba.cache import (
    MAGIC,
    CorruptCacheError,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    load_arrays,
    load_state,
    read_checked,
    save_arrays,
    save_state,
    write_checked,
)
from sb_mitsuba.errors import InputError


def _leftover(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_atomic_write_bytes_and_text(tmp_path):
    atomic_write_bytes(tmp_path / "x" / "b.bin", b"\x00\x01")
    assert (tmp_path / "x" / "b.bin").read_bytes() == b"\x00\x01"
    atomic_write_text(tmp_path / "t.txt", "héllo\n")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo\n"
    assert _leftover(tmp_path) == ["t.txt", "x"]
    assert _leftover(tmp_path / "x") == ["b.bin"]


def test_atomic_path_cleans_up_on_error(tmp_path):
    dest = tmp_path / "out.png"
    seen: list[Path] = []
    with pytest.raises(RuntimeError, match="writer failed"):
        with atomic_path(dest) as tmp:
            seen.append(tmp)
            assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp != dest
            tmp.write_bytes(b"partial")
            raise RuntimeError("writer failed")
    assert not seen[0].exists() and not dest.exists()
    assert _leftover(tmp_path) == []


def test_atomic_path_keeps_old_file_on_error(tmp_path):
    dest = tmp_path / "cfg.toml"
    dest.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(dest) as tmp:
            tmp.write_text("new but incomplete")
            raise KeyboardInterrupt
    assert dest.read_text() == "old"
    assert _leftover(tmp_path) == ["cfg.toml"]


def test_atomic_path_success_replaces(tmp_path):
    dest = tmp_path / "a" / "cfg.toml"
    with atomic_path(dest) as tmp:
        tmp.write_text("new")
        assert not dest.exists()
    assert dest.read_text() == "new"
    assert _leftover(tmp_path / "a") == ["cfg.toml"]


def test_atomic_path_rejects_file_as_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="is a file"):
        atomic_write_text(tmp_path / "f" / "g.txt", "y")


def test_checked_file_round_trip_and_damage(tmp_path):
    p = tmp_path / "c.bin"
    write_checked(p, b"payload" * 100)
    assert p.read_bytes().startswith(MAGIC)
    assert read_checked(p) == b"payload" * 100
    data = p.read_bytes()
    damaged = {"truncated": data[: len(data) // 2], "empty": b"",
               "flipped": data[:-10] + bytes(b ^ 1 for b in data[-10:]),
               "other format": b"PK" + data[2:]}
    for what, raw in damaged.items():
        p.write_bytes(raw)
        with pytest.raises(CorruptCacheError):
            read_checked(p)
        assert issubclass(CorruptCacheError, ValueError), what
    with pytest.raises(FileNotFoundError):
        read_checked(tmp_path / "missing.bin")


def test_arrays_and_state_round_trip(tmp_path):
    a = np.arange(12, dtype=np.int8).reshape(3, 4)
    save_arrays(tmp_path / "a.npz", a=a, b=np.float32(2.5))
    got = load_arrays(tmp_path / "a.npz")
    np.testing.assert_array_equal(got["a"], a)
    assert got["a"].dtype == np.int8 and float(got["b"]) == 2.5
    save_state(tmp_path / "s.pt", {"t": torch.arange(4), "x": 1})
    st = load_state(tmp_path / "s.pt")
    assert st["x"] == 1 and torch.equal(st["t"], torch.arange(4))
    # A checksum-valid payload that is not a torch file is still refused.
    write_checked(tmp_path / "junk.pt", b"not a torch file")
    with pytest.raises(CorruptCacheError):
        load_state(tmp_path / "junk.pt")


# --------------------------------------------------------------------------------------------
# Where the cache lives; one entry built once by concurrent processes (issue #15)
# --------------------------------------------------------------------------------------------


def test_default_cache_dir(monkeypatch, tmp_path):
    from sb_mitsuba.cache import default_cache_dir

    monkeypatch.setenv("SB_MITSUBA_CACHE", str(tmp_path / "mine"))
    assert default_cache_dir() == tmp_path / "mine"
    monkeypatch.delenv("SB_MITSUBA_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))  # the Linux convention
    assert default_cache_dir() == tmp_path / "xdg" / "sb_mitsuba"


def test_load_or_build_rebuilds_damaged_entries(tmp_path):
    from sb_mitsuba.cache import load_or_build

    path, builds = tmp_path / "e.npz", []

    def get():
        return load_or_build(path, lambda p: load_arrays(p)["a"],
                             lambda: builds.append(1) or np.arange(5),
                             lambda p, a: save_arrays(p, a=a))

    assert get().tolist() == [0, 1, 2, 3, 4] and len(builds) == 1
    assert get().tolist() == [0, 1, 2, 3, 4] and len(builds) == 1  # a hit
    path.write_bytes(path.read_bytes()[:-7])  # half-written
    assert get().tolist() == [0, 1, 2, 3, 4] and len(builds) == 2  # detected, rebuilt
    assert load_arrays(path)["a"].tolist() == [0, 1, 2, 3, 4]  # and the entry is valid again


_BUILDER = r"""
import json, os, sys, time
from pathlib import Path

cache, go, log = map(Path, sys.argv[1:4])
from sb_mitsuba.style import dictionary

real = dictionary.build_dictionary


def counting(*a, **k):  # records every real build; slow, so the two processes overlap
    with open(log, "a") as f:
        f.write(f"{os.getpid()}\n")
    time.sleep(1.5)
    return real(*a, **k)


dictionary.build_dictionary = counting
import numpy as np
from sb_mitsuba.style.features import get_extractor

style = np.random.default_rng(0).random((64, 64, 3)).astype(np.float32)
extractor = get_extractor("cpu", 4)
(go.parent / f"ready-{os.getpid()}").write_text("")
while not go.exists():
    time.sleep(0.005)
d = dictionary.build_or_load(style, cache_dir=cache, tau=45.0, etf_radius=2, etf_iterations=1,
                             extractor=extractor)
print(json.dumps({"n": int(d.features.shape[0]), "sum": float(d.features.float().sum())}))
"""


def test_two_processes_build_one_dictionary_once(tmp_path):
    """Two real processes ask for the same style dictionary at the same moment: both succeed
    with the same dictionary, it was built once (the second waited for the first's lock and
    loaded its entry), and the cache holds one valid entry and no temporary file."""
    import json
    import os
    import subprocess
    import sys

    from sb_mitsuba.style.dictionary import StyleDictionary

    cache, go, log = tmp_path / "cache", tmp_path / "go", tmp_path / "builds.log"
    script = tmp_path / "builder.py"
    script.write_text(_BUILDER)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    procs = [subprocess.Popen([sys.executable, str(script), str(cache), str(go), str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env) for _ in range(2)]
    import time

    t0 = time.monotonic()
    while len(list(tmp_path.glob("ready-*"))) < 2:  # both have imported torch, loaded VGG
        assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        assert time.monotonic() - t0 < 240
        time.sleep(0.05)
    go.write_text("go")  # now both ask at once
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    assert results[0] == results[1] and results[0]["n"] > 0
    assert len(log.read_text().split()) == 1  # built once
    entries = [p for p in cache.iterdir() if p.suffix == ".pt"]
    assert len(entries) == 1 and not [p for p in cache.iterdir() if ".tmp" in p.name]
    d = StyleDictionary.load(entries[0])  # valid: checksum, format and shapes
    assert d.features.shape[0] == results[0]["n"]
