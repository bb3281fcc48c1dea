# Two commands do everything on a fresh Debian/Ubuntu machine (as root, or with sudo):
#   make demo   stylize the bundled Spot scene (writes out/demo/)
#   make test   run the test suite (and the Blender add-on's tests, in .venv-blender/)
#   make blender-zip   the Blender extension zip (dist/stylebrush-<version>.zip)
# Both run `make setup` first (idempotent): libLLVM >= 16 from apt where missing, a virtual
# environment in .venv/ with the package and its pinned dependencies.

PY      := .venv/bin/python
STAMP   := .venv/.sb_installed
# Blender as a Python module, for the add-on's tests only (its own venv: Blender's interpreter).
BPY     := .venv-blender/bin/python
export DRJIT_LIBLLVM_PATH ?= $(shell bash .ci/find_llvm.sh)

.PHONY: setup setup-cuda setup-blender blender-zip demo test test-slow bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml .ci/setup.sh
	bash .ci/setup.sh
	touch $(STAMP)

# The same venv with PyPI's CUDA build of torch (Linux x86_64; needs an NVIDIA driver).
setup-cuda:
	TORCH_SPEC="torch==2.13.0 --index-url https://pypi.org/simple" bash .ci/setup.sh

setup-blender:
	bash .ci/setup_blender.sh

blender-zip:
	python3 blender/package.py dist

demo: setup
	$(PY) -m sb_mitsuba.cli run scenes/spot/spot.xml --style scenes/styles/starry_night.jpg \
		--preset preview --out out/demo --force

test: setup setup-blender
	$(PY) -m pytest -q --durations=30
	STYLEBRUSH_PYTHON=$(CURDIR)/$(PY) $(BPY) -m pytest -q tests/blender

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(PY) -m ruff check sb_mitsuba tests benchmarks blender

bench: setup
	$(PY) benchmarks/speed.py --preset paper
	$(PY) benchmarks/bench_fragments.py
	$(PY) benchmarks/bench_etf.py
	$(PY) benchmarks/bench_loss.py

clean:
	rm -rf out .cache
