# msbs workspace. `make demo` and `make test` work on a fresh machine (python3.11,
# pip, gcc/g++, cmake, make): they run `make setup` first, which is a no-op once done.
SHELL := /bin/bash
IN_ENV := scripts/in-env
PYTEST_ARGS ?=

.PHONY: help setup build test lint demo bench clean distclean

help:
	@echo "make setup     .venv + pinned ROS 2 Jazzy wheels + colcon build (idempotent)"
	@echo "make build     setup, then colcon build again even if nothing changed"
	@echo "make test      setup, then pytest tests (PYTEST_ARGS='-k ...' to narrow)"
	@echo "make lint      setup, then ruff check, ruff format --check and mypy (all three run)"
	@echo "make demo      setup, then the demo"
	@echo "make bench     setup, then every bench/*.py"
	@echo "make clean     remove build/ install/ log/ (distclean: also .venv)"
	@echo "scripts/in-env <cmd> runs <cmd> in the sourced environment"

setup:
	@scripts/setup.sh

build:
	@scripts/setup.sh --rebuild

test: setup
	@$(IN_ENV) python -m pytest tests $(PYTEST_ARGS)

# The three checks of CONTRIBUTING.md, each run even when one before it fails, so one
# pass shows everything; fails if any failed. Configuration: ruff.toml, mypy.ini.
lint: setup
	@rc=0; \
	echo "== ruff check"; $(IN_ENV) ruff check . || rc=1; \
	echo "== ruff format --check"; $(IN_ENV) ruff format --check --output-format concise . || rc=1; \
	echo "== mypy (mypy.ini)"; $(IN_ENV) mypy || rc=1; \
	exit $$rc

# The main job: the paper's scenarios on the ROS graph (lockstep, separate processes),
# bags in bags/demo-<time>/, figures and the comparison table in reports/ (~3 min).
demo: setup
	@$(IN_ENV) msbs demo --out reports

# Every bench/*.py at its defaults (budget 5 min); each writes bench/results/<name>.json,
# and all of them together bench/results/bench-<UTC time>.json (BENCHMARKS.md).
bench: setup
	@shopt -s nullglob; scripts=(bench/bench_*.py); \
	if [ $${#scripts[@]} -eq 0 ]; then echo "bench: no bench/*.py yet"; fi; \
	export MSBS_BENCH_RUN=$$(date -u +%Y%m%dT%H%M%SZ); start=$$(date +%s); \
	echo "bench: $$(uptime)"; \
	for b in "$${scripts[@]}"; do echo "== $$b"; t=$$(date +%s); \
	  $(IN_ENV) python "$$b" || exit 1; echo "== $$b: $$(( $$(date +%s) - t )) s"; done; \
	echo "bench: $$(( $$(date +%s) - start )) s in all, $$(uptime); results in" \
	  "bench/results/bench-$$MSBS_BENCH_RUN.json"

clean:
	rm -rf build install log

distclean: clean
	rm -rf .venv
