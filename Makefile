# The two set-up commands of the README: `make demo` and `make test`.
# Both create .venv from constraints.txt (exact pins) on first use; nothing else is needed
# on the machine but Python >= 3.10, gcc and make.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out/demo

.PHONY: demo test venv deps clean notebooks

venv: $(STAMP)

# System libraries of the C runtime: comedilib for --rig comedi (optional: its tests skip without it);
# libcrypto (tuning HMAC) and zlib (packet CRC) come with gcc's usual -dev set.  Best effort: installs
# only what is missing, only as root with apt-get, and never fails the build.
DEPS_STAMP := $(VENV)/.deps
deps: $(DEPS_STAMP)
$(DEPS_STAMP): $(STAMP)
	@if [ -f /usr/include/comedilib.h ]; then echo "deps: comedilib present"; \
	elif command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" -eq 0 ]; then \
	    echo "deps: installing libcomedi-dev (apt-get)"; \
	    (apt-get install -y -qq --no-install-recommends libcomedi-dev >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq --no-install-recommends libcomedi-dev >/dev/null 2>&1)) \
	    || echo "deps: libcomedi-dev not installed; --rig comedi will be unavailable"; \
	else echo "deps: no apt-get/root: install libcomedi-dev yourself for --rig comedi"; fi
	@touch $(DEPS_STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $(STAMP)

demo: $(DEPS_STAMP)
	MPLBACKEND=Agg $(PY) -m telemicro_demo --out $(OUT)

# Two phases: everything else on both cores (pytest-xdist, one worker per core, each test file on
# one worker so its module fixtures run once; the longest files first, tests/conftest.py), then the wall-clock sensitive tests (marker
# `timing`: real-time loop, deadlines, watchdogs, TSan, timeouts) alone, so no other worker shares
# the CPU with them.  `pytest` without options still runs everything serially.
test: $(DEPS_STAMP)
	MPLBACKEND=Agg $(PY) -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder -m "not timing"
	MPLBACKEND=Agg $(PY) -m pytest -q -m timing

# Re-execute the notebooks and keep their outputs and figures (commit the .ipynb files).
notebooks: $(DEPS_STAMP)
	$(PY) notebooks/run_notebooks.py

clean:
	rm -rf $(VENV) out build *.egg-info
