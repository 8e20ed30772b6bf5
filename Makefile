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
	@echo "make lint      ruff check"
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

lint: setup
	@$(IN_ENV) ruff check .

# Until the demo lands: the smallest simulation the CLI offers, if it exists yet.
demo: setup
	@if $(IN_ENV) python -c 'import msbs_bringup.cli' 2>/dev/null; then \
		$(IN_ENV) msbs sim; \
	else \
		echo "demo: msbs_bringup.cli is not there yet; the workspace is set up (make test)"; \
	fi

bench: setup
	@shopt -s nullglob; scripts=(bench/*.py); \
	if [ $${#scripts[@]} -eq 0 ]; then echo "bench: no bench/*.py yet"; fi; \
	for b in "$${scripts[@]}"; do echo "== $$b"; $(IN_ENV) python "$$b" || exit 1; done

clean:
	rm -rf build install log

distclean: clean
	rm -rf .venv
