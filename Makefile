# make test: the test suite on CPU, without the cases marked slow, on two pytest-xdist workers (one test file per worker) (make test-all runs them too).  make demo: the mode comparison at a tiny scale on the CPU (C engine) and its report (mjx_dlo/demo.py).
# Both create .venv when it is missing and install the project into it first (with uv, or pip where uv fails).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: test test-all demo install

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# uv (from PyPI) resolves and downloads in parallel: a fresh install took 29 s, pip's 85 s, on 2
# cores. The same versions either way; pip installs where uv cannot be had or fails. uv is pinned
# so that a new release cannot change how the project resolves unnoticed.
install: $(PY)
	($(PY) -m pip install --quiet uv==0.13.15 && $(VENV)/bin/uv pip install --quiet --python $(PY) -e '.[test]') \
	  || $(PY) -m pip install --quiet -e '.[test]'

test: install
	$(PY) -m pytest -q -m "not slow" -n 2 --dist loadfile --no-loadscope-reorder

test-all: install
	$(PY) -m pytest -q

demo: install
	$(PY) -m mjx_dlo.demo
