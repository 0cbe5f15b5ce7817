# rsv_drake: `make demo` runs the main job, `make test` the whole suite.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test lint clean

$(PY):
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install -q -e ".[test]"
	$(PY) -m ipykernel install --sys-prefix --name rsv_drake --display-name "Python (rsv_drake)"
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(VENV)/bin/rsv demo

test: install
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check rsv_drake tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info
