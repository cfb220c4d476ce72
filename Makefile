# One virtualenv for everything; `make demo` runs the whole chain, `make test` the test suite.
VENV ?= .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: install chromium demo test test-slow bench clean

$(BIN)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# The CPU wheel of torch first: an unpinned torch would pull a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,doom,postgres,minari,ray]'
	touch $@

install: $(BIN)/.installed chromium

# Headless Chromium for the HTML report's browser check (tests/test_report_html.py). Installed from
# the distribution when missing and we are root (CI runs as root on a fresh machine); a failed
# install only makes that one test skip.
chromium:
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
			|| echo "chromium could not be installed: the HTML report's browser check will skip"; \
	else echo "chromium not found (install it as root: apt-get install chromium); the browser check will skip"; fi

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
