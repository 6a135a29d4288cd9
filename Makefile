# The virtual environment lives in .venv at the repository root and is (re)built
# whenever pyproject.toml changes, so `make test` and `make demo` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Quiet installs: no pip version notice, and not setuptools' warning that an editable
# install's folders shadow the package (what an editable install is for), which would
# otherwise open the output of `make demo` on a fresh clone.
PIP := PYTHONWARNINGS="ignore:Editable installation" $(BIN)/python -m pip install --quiet \
	--disable-pip-version-check

.PHONY: test demo lint bench screenshots clean

$(STAMP): pyproject.toml clients/python/pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) -e '.[service,plots,postgres,dask,dev]'
	$(PIP) -e 'clients/python[live]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

# Two tests at a time (most wait on processes, sockets and the clock), a file's tests in
# one worker (they share its fixtures), in the order collected (the soak first, not the
# files of most tests); then the tests marked alone, by themselves:
# they time labels against real time, load the machine on purpose, or (Schemathesis's)
# are not made for pytest-xdist.
test: lint
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder -m "not alone"
	$(BIN)/python -m pytest -m alone

# The web view's pictures in docs/screenshots/, taken by its browser tests (docs/web.md).
screenshots: $(STAMP)
	MDSSB_SCREENSHOTS=1 $(BIN)/python -m pytest -q tests/web

demo: $(STAMP)
	$(BIN)/mdssb demo

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_library.py --scales 1 --hmm
	$(BIN)/python benchmarks/bench_library.py --scales 1,100
	$(BIN)/python benchmarks/bench_stream.py
	$(BIN)/python benchmarks/bench_work_thread.py --sessions 250 --seconds 10
	$(BIN)/python benchmarks/bench_mining.py
	$(BIN)/python benchmarks/validate_watch.py
	$(BIN)/python benchmarks/bench_api.py
	$(BIN)/python benchmarks/bench_live.py --sessions 50,100,150,200,250,300,350,400 --duration 60
	$(BIN)/python benchmarks/bench_scale.py --scales 10,100

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
