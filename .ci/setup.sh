#!/usr/bin/env bash
# Idempotent set-up: libLLVM >= 16 (Dr.Jit's LLVM backend crashes on Debian 12's LLVM 14/15
# with "Cannot select fmaximum"), a virtual environment at .venv/ with the package installed.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "$(bash .ci/find_llvm.sh)" ]; then
  echo "setup: no libLLVM >= 16 found; installing libllvm19 with apt"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
# torch first and pinned: 2.13.0 is the CPU wheel; an unpinned torch pulls a CUDA build.
# TORCH_SPEC overrides it (`make setup-cuda`: PyPI's CUDA build of the same version).
# shellcheck disable=SC2086
.venv/bin/pip install -q --disable-pip-version-check ${TORCH_SPEC:-torch==2.13.0}
.venv/bin/pip install -q --disable-pip-version-check -e ".[dev,unwrap,batch]"
echo "setup: ok (DRJIT_LIBLLVM_PATH=$(bash .ci/find_llvm.sh))"
