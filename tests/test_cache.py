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
