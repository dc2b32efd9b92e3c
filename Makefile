# AGEBOT: the whole set-up on a fresh machine is `make run` or `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
ARGS   ?=

.PHONY: run test bench lint clean chromium iproute2

$(VENV)/.installed: pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e .
	$(PY) -c "from agebot_core.planning import warm_up_feed_cycle; warm_up_feed_cycle()"
	touch $@

$(VENV)/.installed-test: pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,bench]'
	$(PY) -c "from agebot_core.planning import warm_up_feed_cycle; warm_up_feed_cycle()"
	touch $(VENV)/.installed $@

# Debian's chromium for the browser tests, installed only when they exist.
chromium:
	@if ls tests/browser/test_*.py >/dev/null 2>&1 && ! command -v chromium >/dev/null 2>&1; then \
		echo "installing Debian's chromium for the browser tests"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	fi

# iproute2's `ss -K` cuts one drive's TCP link in the fault tests (tests/integration/test_faults.py).
iproute2:
	@if ! command -v ss >/dev/null 2>&1; then \
		echo "installing Debian's iproute2 (ss) for the link-cut fault test"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2; \
	fi

run: $(VENV)/.installed
	$(VENV)/bin/agebot serve $(ARGS)

lint: $(VENV)/.installed-test
	$(VENV)/bin/ruff check $(wildcard agebot_core server bench tests examples)
	$(VENV)/bin/mypy

test: $(VENV)/.installed-test chromium iproute2 lint
	$(PY) -m pytest -q $(ARGS)

bench: $(VENV)/.installed-test
	$(PY) -m bench $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache .hypothesis
