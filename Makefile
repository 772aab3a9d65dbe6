# Every target sets up what it needs: `make run` and `make test` work on a fresh machine.
# The venv is made from Debian's Python so that Aravis (GObject introspection, `gi`) is
# importable; system packages come from deploy/install-system-deps.sh, never by hand.
SHELL := /bin/bash
PYTHON_SYS ?= /usr/bin/python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SYSDEPS := $(VENV)/.system-deps
DURATION ?= 3600

.PHONY: run test lint bench soak clean system-deps

$(SYSDEPS): deploy/install-system-deps.sh
	bash deploy/install-system-deps.sh
	@mkdir -p $(VENV) && touch $@

$(STAMP): pyproject.toml $(SYSDEPS)
	@test -x $(PY) || $(PYTHON_SYS) -m venv --system-site-packages $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	@touch $@

system-deps: $(SYSDEPS)

run: $(STAMP)
	$(VENV)/bin/microrig run --duration 20 --goal "1619 1314 -500 um" --record out/demo.mcap

test: $(STAMP) lint
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports

bench: $(STAMP)
	$(PY) -m tests.bench

soak: $(STAMP)
	$(PY) -m tests.soak --duration $(DURATION)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
