# The two set-up commands: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
OUT    ?= out

.PHONY: demo test test-long lint bench bench-peers bench-segment install install-test clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -qq --upgrade pip

$(VENV)/.installed: $(PY) pyproject.toml constraints.txt
	$(PIP) install -qq -e . -c constraints.txt
	touch $@

$(VENV)/.installed-test: $(PY) pyproject.toml constraints.txt
	$(PIP) install -qq -e '.[dev,train,sweep]' -c constraints.txt
	touch $@

install: $(VENV)/.installed

install-test: $(VENV)/.installed-test

demo: install
	$(VENV)/bin/jamgym figures --out $(OUT)/figures

test: install-test
	$(PY) -m pytest -q -n auto --dist loadfile --durations=20

# the whole suite with the extra cases marked `long` (about 10 more CPU minutes)
test-long: install-test
	JAMGYM_LONG_TESTS=1 $(PY) -m pytest -q -n auto --dist loadfile --durations=20

lint: install-test
	$(VENV)/bin/ruff check jamgym envs agents tests benchmarks

bench: install
	$(PY) benchmarks/granular.py

bench-peers: install
	$(PY) benchmarks/peers.py

bench-segment: install
	$(PIP) install -qq -e '.[bench]' -c constraints.txt
	$(PY) benchmarks/segment.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache
