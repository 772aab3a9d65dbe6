# Every target sets up what it needs: `make run` and `make test` work on a fresh machine.
# The venv is made from Debian's Python so that Aravis (GObject introspection, `gi`) is
# importable; system packages come from deploy/install-system-deps.sh, never by hand.
SHELL := /bin/bash
PYTHON_SYS ?= /usr/bin/python3
VENV := .venv
PY := $(VENV)/bin/python
RUN_STAMP := $(VENV)/.installed-run
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench
WARM := $(VENV)/.warm
KERNEL_SOURCES := $(wildcard daemon/geometry/_kernel.py daemon/control/_kernel.py \
	daemon/vision/_extract_kernel.py daemon/vision/edges.py sim_backends/render.py)
SYSDEPS := $(VENV)/.system-deps
DURATION ?= 3600
# The suite's numba cache (and the daemons it starts): a known place, so the second run is warm.
export NUMBA_CACHE_DIR ?= $(CURDIR)/$(VENV)/numba-cache
# Two workers (this is a 2-core machine); tests/conftest.py keeps the real-time tests in one
# xdist group, so they never run beside each other.
PYTEST_XDIST ?= -n 2 --dist loadgroup

.PHONY: run test test-full warm lint docs bench soak clean system-deps

$(SYSDEPS): deploy/install-system-deps.sh
	bash deploy/install-system-deps.sh
	@mkdir -p $(VENV) && touch $@

# Three install sets: running (`make run`), the suite (`make test`: + dev) and the benchmarks
# (+ bench: coal and python-fcl, ~300 MB that nothing else needs).
$(RUN_STAMP): pyproject.toml $(SYSDEPS)
	@echo "make: installing microrig and what running needs into $(VENV) (a minute on a fresh machine)"
	@test -x $(PY) || $(PYTHON_SYS) -m venv --system-site-packages $(VENV)
	@$(PY) -m pip install --quiet --upgrade pip
	@$(PY) -m pip install --quiet -e .
	@touch $@

$(STAMP): $(RUN_STAMP)
	@echo "make: installing the test and docs tools (.[dev,docs])"
	@$(PY) -m pip install --quiet -e '.[dev,docs]'
	@touch $@

$(BENCH_STAMP): $(STAMP)
	@echo "make: installing the benchmarks' reference libraries (.[bench])"
	@$(PY) -m pip install --quiet -e '.[dev,docs,bench]'
	@touch $@

# The numba kernels compiled into NUMBA_CACHE_DIR once (again only when a kernel changes), so
# that neither the daemon nor the test workers compile them at start.
$(WARM): $(RUN_STAMP) $(KERNEL_SOURCES)
	@echo "make: compiling the numba kernels into $(NUMBA_CACHE_DIR) (about a minute of CPU, once)"
	@$(VENV)/bin/microrig warmup
	@touch $@

system-deps: $(SYSDEPS)

run: $(WARM)
	$(VENV)/bin/microrig run --duration "20 s" --goal "1619 1314 -500 um" --record out/demo.mcap

# The kernels are compiled once into NUMBA_CACHE_DIR before the workers start (else each worker
# compiles them at import, both at once).
warm: $(WARM)

# MICRORIG_TEST_DEPTH (tests/depth.py): ci runs fewer hypothesis examples, full today's counts.
# Prints pytest's wall time and the whole target's at the end, pass or fail.
define run_suite
	@t0=$$EPOCHREALTIME; \
	$(MAKE) --no-print-directory lint warm || exit $$?; \
	t1=$$EPOCHREALTIME; \
	MICRORIG_TEST_DEPTH=$(1) $(PY) -m pytest -q $(PYTEST_XDIST) $(3); rc=$$?; \
	t2=$$EPOCHREALTIME; \
	$(PY) -c 'import sys; a, b, c = map(float, sys.argv[1:4]); \
	print(f"make $(2): pytest {c - b:.0f} s wall, {c - a:.0f} s in all (depth $(1), pytest exit {sys.argv[4]})")' \
	$$t0 $$t1 $$t2 $$rc; exit $$rc
endef

test: $(STAMP)
	$(call run_suite,ci,test,-m "not slow")

test-full: $(STAMP)
	$(call run_suite,full,test-full)

# The docs site, strict: a warning or a broken link fails (never -q: it hides the warnings).
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

# mypy --strict, not pyright (issue 17): pip-installed, no Node; it checks Protocols structurally.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

# Every bench; the run (date, commit, machine, each figure with its command) goes to JSON, by
# default docs/bench.json, and docs/performance.md is written from it. `make bench JSON=PATH`
# writes the JSON elsewhere and leaves the page alone; QUICK=0 runs the geometry benches at full
# size (tens of minutes instead of minutes). A bench that raises fails the target, after the
# page (which lists it) is written.
JSON ?= docs/bench.json
QUICK ?= 1
bench: $(BENCH_STAMP)
	MICRORIG_BENCH_QUICK=$(QUICK) $(PY) -m tests.bench --json $(JSON); rc=$$?; \
	if [ "$(JSON)" = docs/bench.json ]; then $(PY) docs/gen_performance.py || rc=1; fi; exit $$rc

soak: $(STAMP)
	$(PY) -m tests.soak --duration $(DURATION)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis .mypy_cache
