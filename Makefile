# Two commands do everything on a fresh Debian/Ubuntu machine (as root, or with sudo):
#   make demo   stylize the bundled Spot scene (writes out/demo/)
#   make test   run the test suite (and the Blender add-on's tests, in .venv-blender/)
# Both run `make setup` first (idempotent): libLLVM >= 16 from apt where missing, a virtual
# environment in .venv/ with the package and its pinned dependencies. `make help` lists the
# targets (each target's `## ` comment is its line there).

PY      := .venv/bin/python
STAMP   := .venv/.sb_installed
# Blender as a Python module, for the add-on's tests only (its own venv: Blender's interpreter).
BPY     := .venv-blender/bin/python
export DRJIT_LIBLLVM_PATH ?= $(shell bash .ci/find_llvm.sh)

.PHONY: help setup setup-cuda setup-blender blender-zip demo test test-slow bench lint clean

setup: $(STAMP) ## libLLVM >= 16 where missing, .venv/ with the package (idempotent)

help: ## list the targets
	@awk 'BEGIN {FS = ":[^#]*## "} /^[a-zA-Z][a-zA-Z0-9_-]*:[^#]*## / {printf "  %-14s %s\n", $$1, $$2}' $(MAKEFILE_LIST)

$(STAMP): pyproject.toml .ci/setup.sh
	bash .ci/setup.sh
	touch $(STAMP)

# The CPU torch of `make setup` satisfies torch==2.13.0 too, so it is removed first; pip's
# local configuration is ignored so that torch comes from PyPI's default (CUDA) build.
setup-cuda: ## .venv/ with PyPI's CUDA build of torch (Linux x86_64, NVIDIA driver)
	@if [ -x $(PY) ] && $(PY) -c "import sys, torch; sys.exit(torch.version.cuda is not None)" 2>/dev/null; \
	then echo "setup-cuda: removing the CPU build of torch"; $(PY) -m pip uninstall -y -q torch; fi
	PIP_CONFIG_FILE=/dev/null TORCH_SPEC="torch==2.13.0" bash .ci/setup.sh
	touch $(STAMP)

setup-blender: ## .venv-blender/ with Blender as a Python module, for the add-on's tests
	bash .ci/setup_blender.sh

blender-zip: ## the Blender extension zip (dist/stylebrush-<version>.zip)
	python3 blender/package.py dist

demo: setup ## stylize the bundled Spot scene with The Starry Night (out/demo/)
	$(PY) -m sb_mitsuba.cli run scenes/spot/spot.xml --style scenes/styles/starry_night.jpg \
		--preset preview --out out/demo --force

test: setup setup-blender ## the test suite (slow tests excluded), then the add-on's tests
	$(PY) -m pytest -q --durations=30
	STYLEBRUSH_PYTHON=$(CURDIR)/$(PY) $(BPY) -m pytest -q tests/blender

test-slow: setup ## only the tests marked slow
	$(PY) -m pytest -q -m slow

lint: setup ## ruff over the package, tests, benchmarks, add-on and examples
	$(PY) -m ruff check sb_mitsuba tests benchmarks blender examples

bench: setup ## seconds per step at the paper preset, and the precomputation's time
	$(PY) benchmarks/speed.py --preset paper
	$(PY) benchmarks/bench_precompute.py

clean: ## remove out/ and .cache/
	rm -rf out .cache
