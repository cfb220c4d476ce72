# One virtualenv for everything; `make demo` runs the whole chain, `make test` the test suite.
VENV ?= .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: install demo test test-slow bench clean

$(BIN)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# The CPU wheel of torch first: an unpinned torch would pull a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,doom]'
	touch $@

install: $(BIN)/.installed

demo: install
	$(BIN)/tarp demo

test: install
	$(BIN)/pytest -q

test-slow: install
	$(BIN)/pytest -q -m slow

bench: install
	$(BIN)/python benchmarks/env_speed.py
	$(BIN)/python benchmarks/transfer_speed.py
	$(BIN)/python benchmarks/pretrain_speed.py

clean:
	rm -rf $(VENV) tarp-demo .pytest_cache
