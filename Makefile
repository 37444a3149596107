# ventnav: `make demo` runs the main job, `make test` the whole suite. Both create .venv themselves.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.ventnav-installed

.PHONY: demo test bench bench-compress bench-sitl bench-slow clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m companion demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: bench-compress bench-sitl bench-slow

bench-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench-compress: $(STAMP)
	$(PY) tests/benchmarks/bench_compress.py

bench-sitl: $(STAMP)
	$(PY) tests/benchmarks/bench_sitl.py
	$(PY) tests/benchmarks/bench_sitl_autopilot.py
	$(PY) tests/benchmarks/bench_sitl_mavlink.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
