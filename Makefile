# One entry point for the chores. `make test` is the README's test command and what CI runs.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: install test test-rust test-python lint bench clean

$(PY):
	python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

install: $(PY)
	$(PY) -m pip install -e ".[test]"

test: install test-rust test-python

test-rust:
	cargo test -p gpcore
	cargo test -p gpcore-py --lib   # the CSV reader/writer's unit tests (no Python needed)

test-python:
	$(PY) -m mypy.stubtest kinect_recon._gpcore
	$(PY) -m mypy python/kinect_recon   # the package's annotations ([tool.mypy] in pyproject.toml)
	$(VENV)/bin/lint-imports   # the package's layers and no import circles (pyproject.toml, docs/layout.md)
	$(PY) -m pytest

lint:
	cargo clippy -p gpcore -p gpcore-py --all-targets -- -D warnings

bench:
	cargo bench -p gpcore

clean:
	rm -rf target $(VENV)
