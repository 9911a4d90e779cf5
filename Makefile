# The README's two commands: `make demo` and `make test`. Both set everything up themselves.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
# Keep numba's JIT cache inside the checkout so repeated runs reuse compiled kernels.
export NUMBA_CACHE_DIR ?= $(CURDIR)/.cache/numba
export MPLBACKEND ?= Agg

.PHONY: demo test venv clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	# rerun's CLI collects usage analytics unless told not to.
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(VENV)/bin/wmra demo

test: venv
	$(PY) -m pytest

clean:
	rm -rf $(VENV) .cache out
