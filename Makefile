# Anthropose: every target sets up .venv from pinned versions first.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: eval test test-fast bench extension clean venv

venv: $(STAMP)

$(STAMP): requirements.txt
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "Anthropose needs Python 3.11 (Blender 4.2-5.0 and the bpy wheel use it): install it and re-run, or pass PYTHON=/path/to/python3.11"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

eval: $(STAMP)
	$(PY) -m evaluation run render_configs/default.toml

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not blender"

bench: $(STAMP)
	$(PY) -m benchmarks

extension: $(STAMP)
	$(PY) tools/build_extension.py

clean:
	rm -rf $(VENV) dist build reports .pytest_cache
