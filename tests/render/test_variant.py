"""libLLVM discovery (``find_libllvm``) on fake Linux, macOS and Windows trees, the SetupError's
advice when none is found, and ``stylebrush --version``."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from sb_mitsuba.errors import SetupError
from sb_mitsuba.render import variant as v


def touch(root, rel: str):
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"\x7fELF")
    return p


def link(root, rel: str, target: str):
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.symlink_to(target)
    return p


def test_linux_newest_recent_enough(tmp_path):
    # Debian 12 with the backport: 14 and 15 abort Dr.Jit, 19 is the one.
    touch(tmp_path, "usr/lib/x86_64-linux-gnu/libLLVM-14.so.1")
    link(tmp_path, "usr/lib/x86_64-linux-gnu/libLLVM-15.so", "libLLVM-15.so.1")
    touch(tmp_path, "usr/lib/x86_64-linux-gnu/libLLVM-15.so.1")
    touch(tmp_path, "usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    touch(tmp_path, "usr/lib/llvm-14/lib/libLLVMX86CodeGen.a")  # a static part: never
    got = v.find_libllvm({}, "linux", tmp_path)
    assert got == str(tmp_path / "usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    # A versioned folder says what an unversioned name does not.
    link(tmp_path, "usr/lib/llvm-20/lib/libLLVM.so", "libLLVM.so.20.1")
    touch(tmp_path, "usr/lib/llvm-20/lib/libLLVM.so.20.1")
    assert v.find_libllvm({}, "linux", tmp_path).startswith(str(tmp_path / "usr/lib/llvm-20"))
    assert v.find_libllvm({}, "linux2", tmp_path)  # older sys.platform spelling


def test_linux_only_old_llvm_is_none(tmp_path):
    touch(tmp_path, "usr/lib/x86_64-linux-gnu/libLLVM-14.so.1")
    link(tmp_path, "usr/lib/llvm-15/lib/libLLVM-15.so", "../../libLLVM-15.so.1")
    assert v.find_libllvm({}, "linux", tmp_path) is None
    assert v.find_libllvm({}, "linux", tmp_path / "empty") is None


def test_environment_variable_wins_unless_too_old(tmp_path):
    touch(tmp_path, "usr/lib/aarch64-linux-gnu/libLLVM-18.so.1")
    mine = touch(tmp_path, "opt/mine/libLLVM-17.so")
    assert v.find_libllvm({"DRJIT_LIBLLVM_PATH": str(mine)}, "linux", tmp_path) == str(mine)
    old = touch(tmp_path, "opt/old/libLLVM-14.so")
    want = str(tmp_path / "usr/lib/aarch64-linux-gnu/libLLVM-18.so.1")
    assert v.find_libllvm({"DRJIT_LIBLLVM_PATH": str(old)}, "linux", tmp_path) == want
    gone = str(tmp_path / "nowhere/libLLVM-19.so")
    assert v.find_libllvm({"DRJIT_LIBLLVM_PATH": gone}, "linux", tmp_path) == want


def test_macos_homebrew(tmp_path):
    # Homebrew: opt/llvm links to the Cellar's versioned folder; the library's name has none.
    touch(tmp_path, "opt/homebrew/Cellar/llvm/19.1.7/lib/libLLVM.dylib")
    link(tmp_path, "opt/homebrew/opt/llvm", "../Cellar/llvm/19.1.7")
    touch(tmp_path, "usr/local/opt/llvm@15/lib/libLLVM.dylib")  # Intel Homebrew, too old
    got = v.find_libllvm({}, "darwin", tmp_path)
    assert got == str(tmp_path / "opt/homebrew/opt/llvm/lib/libLLVM.dylib")
    assert v.find_libllvm({}, "linux", tmp_path) is None  # other platforms' places: not looked in


def test_macos_intel_homebrew(tmp_path):
    touch(tmp_path, "usr/local/Cellar/llvm/18.1.8/lib/libLLVM.dylib")
    link(tmp_path, "usr/local/opt/llvm", "../Cellar/llvm/18.1.8")
    assert v.find_libllvm({}, "darwin", tmp_path) == str(tmp_path /
                                                          "usr/local/opt/llvm/lib/libLLVM.dylib")


def test_windows_llvm_installer(tmp_path):
    dll = touch(tmp_path, "Program Files/LLVM/bin/LLVM-C.dll")  # C:\Program Files\LLVM
    assert v.find_libllvm({}, "win32", tmp_path) == str(dll)
    assert v.find_libllvm({}, "win32", tmp_path / "empty") is None


def test_install_hint_names_every_platform(monkeypatch):
    for plat in ("linux", "darwin", "win32"):
        monkeypatch.setattr(sys, "platform", plat)
        hint = v.install_hint()
        assert hint.index(v.INSTALL_HINTS[plat]) < len(hint) // 2  # this platform first
        for needle in ("apt-get install", "brew install llvm", "LLVM.LLVM",
                       "DRJIT_LIBLLVM_PATH", "docs/INSTALL.md"):
            assert needle in hint


def test_no_libllvm_is_a_setup_error_with_the_advice(monkeypatch):
    monkeypatch.setattr(v, "find_libllvm", lambda *a, **k: None)
    with pytest.raises(SetupError) as e:
        v.choose_variant("llvm_ad_rgb")
    msg = str(e.value)
    assert "libLLVM >= 16" in msg and "brew install llvm" in msg and "apt-get" in msg, msg


def test_choose_variant_sets_the_variable_when_unset(monkeypatch, variant):
    found = v.find_libllvm({})
    if found is None:
        pytest.skip("no libLLVM >= 16 on this machine")
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    assert v.choose_variant("llvm_ad_rgb") == "llvm_ad_rgb"
    assert os.environ["DRJIT_LIBLLVM_PATH"] == found


def test_cli_version():
    p = subprocess.run([sys.executable, "-m", "sb_mitsuba.cli", "--version"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    line = p.stdout.strip()
    assert line.startswith("stylebrush 0.1.0 (mitsuba ") and "libLLVM: " in line
    assert "\n" not in line
