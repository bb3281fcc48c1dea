# Two commands do everything on a fresh Debian/Ubuntu machine (as root, or with sudo):
#   make demo   stylize the bundled Spot scene (writes out/demo/)
#   make test   run the test suite
# Both run `make setup` first (idempotent): libLLVM >= 16 from apt where missing, a virtual
# environment in .venv/ with the package and its pinned dependencies.

PY      := .venv/bin/python
STAMP   := .venv/.sb_installed
export DRJIT_LIBLLVM_PATH ?= $(shell bash .ci/find_llvm.sh)

.PHONY: setup demo test test-slow bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml .ci/setup.sh
	bash .ci/setup.sh
	touch $(STAMP)

demo: setup
	$(PY) -m sb_mitsuba.cli run scenes/spot/spot.xml --style scenes/styles/starry_night.jpg \
		--preset preview --out out/demo --force

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(PY) -m ruff check sb_mitsuba tests benchmarks

bench: setup
	$(PY) benchmarks/bench_fragments.py
	$(PY) benchmarks/bench_etf.py
	$(PY) benchmarks/bench_loss.py

clean:
	rm -rf out .cache
