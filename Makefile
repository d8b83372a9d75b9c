# Every target bootstraps what it needs: a .venv with idhil installed, and (for tests)
# the mosquitto broker and libfaketime (the host bed's per-site clocks) from apt when the
# machine has none.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.idhil-installed
ITER   ?= 15

# Bytecode caches, even where the shell asks for none: each pytest worker and each site
# process of the slow layer would otherwise compile idhil and re-rewrite every test module
# afresh (some 4 s per worker of the fast layer). __pycache__ is git-ignored.
unexport PYTHONDONTWRITEBYTECODE

.PHONY: demo test test-fast test-hosts bench docs lint mosquitto faketime clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -e '.[test,all,docs]'
	@touch $(STAMP)

mosquitto:
	@if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then \
	  echo "installing mosquitto from apt"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get install -y -q mosquitto >/dev/null 2>&1 || \
	  { $$SUDO apt-get update -q >/dev/null && $$SUDO apt-get install -y -q mosquitto >/dev/null; }; \
	fi

faketime:
	@if [ ! -e /usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1 ] && \
	    ! ls /usr/lib/*/faketime/libfaketime.so.1 >/dev/null 2>&1; then \
	  echo "installing libfaketime from apt"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get install -y -q faketime libfaketime >/dev/null 2>&1 || \
	  { $$SUDO apt-get update -q >/dev/null && \
	    $$SUDO apt-get install -y -q faketime libfaketime >/dev/null; }; \
	fi

demo: $(STAMP)
	$(BIN)/idhil demo --iterations $(ITER)

# Everything: the fast layer, the docs site, then the subprocess and real-time campaigns, the
# fault matrix and the multi-host bed one at a time (they keep their own time on the wall clock).
test: test-fast faketime docs
	$(BIN)/python -m pytest -q -m slow

# The multi-host bed alone (root: network namespaces; part of `make test` too), ~3 min.
test-hosts: $(STAMP) mosquitto faketime
	$(BIN)/python -m pytest -q tests/runtime/realtime/hosts

# The fast layer (under a minute): everything but the tests marked slow, on two workers.
test-fast: $(STAMP) mosquitto
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not slow" -n 2

bench: $(STAMP) mosquitto
	$(BIN)/python bench/lockstep.py
	$(BIN)/python bench/fidelity.py

# The documentation site into site/; --strict fails on any broken link, anchor or include.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs bench/results site .pytest_cache .ruff_cache
