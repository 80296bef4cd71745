# Anthropose: every target sets up its venv from pinned versions first.
#
# .venv                the dev venv: Python 3.11, bpy 5.0.1 (Blender 5.0), numpy/scipy, the harness (requirements.txt)
# .venv-bpy4.2-4.5     Blender 4.2 LTS, 4.3, 4.4, 4.5 LTS test tiers: Python 3.11 (requirements-bpy4.2.txt, ...)
# .venv-bpy5.1/5.2/5.3 Blender 5.1, 5.2, 5.3 test tiers: Python 3.13 (requirements-bpy5.1.txt, ...)
# The Blender tiers hold only bpy, its numpy, pytest and hypothesis: the add-on's SciPy comes from the zip, as in Blender.
PYTHON ?= python3.11
# Python 3.13 for the Blender 5.1-5.3 tiers: python3.13 on PATH, else pyenv's (its shim fails unless 3.13 is selected).
PYTHON313 ?= $(shell for p in python3.13 $$(pyenv root 2>/dev/null)/versions/3.13*/bin/python3.13; do \
                 $$p -c 'import sys; assert sys.version_info[:2] == (3, 13); print(sys.executable)' 2>/dev/null && break; done)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
BLENDER_TIERS := 4.2 4.3 4.4 4.5 5.1 5.2 5.3
PY311_TIERS := 4.2 4.3 4.4 4.5
PY313_TIERS := 5.1 5.2 5.3

.PHONY: eval test test-fast test-blender bench extension clean venv $(addprefix test-blender-,$(BLENDER_TIERS))

venv: $(STAMP)

$(STAMP): requirements.txt
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "Anthropose needs Python 3.11 (Blender 4.2-5.0 and the bpy wheel use it): install it and re-run, or pass PYTHON=/path/to/python3.11"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

$(foreach v,$(PY311_TIERS),.venv-bpy$(v)/.installed): .venv-bpy%/.installed: requirements-bpy%.txt
	test -x .venv-bpy$*/bin/python || $(PYTHON) -m venv .venv-bpy$*
	.venv-bpy$*/bin/python -m pip install --quiet -r $<
	touch $@

$(foreach v,$(PY313_TIERS),.venv-bpy$(v)/.installed): .venv-bpy%/.installed: requirements-bpy%.txt
	test -x .venv-bpy$*/bin/python || $(PYTHON313) -m venv .venv-bpy$*
	.venv-bpy$*/bin/python -m pip install --quiet -r $<
	touch $@

eval: $(STAMP)
	$(PY) -m evaluation run render_configs/default.toml

# Everything once in the dev venv (numpy tests, harness, Blender 5.0 tier), then the Blender tier on 4.2-4.5 and 5.1-5.3.
test: $(STAMP)
	$(PY) -m pytest -q
	$(MAKE) --no-print-directory test-blender

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not blender"

# The real-Blender tier (tests/blender/) on the other Blender versions, installing one zip built from this tree.
test-blender: extension $(addprefix test-blender-,$(BLENDER_TIERS))

$(addprefix test-blender-,$(PY311_TIERS)): test-blender-%: .venv-bpy%/.installed
	ANTHROPOSE_EXTENSION_ZIP=$$(ls $(CURDIR)/dist/anthropose-*-linux_x64.zip | tail -1) .venv-bpy$*/bin/python -m pytest -q -p no:cacheprovider tests/blender

$(addprefix test-blender-,$(PY313_TIERS)): test-blender-%:
	@if [ -z "$(PYTHON313)" ]; then \
	  echo "make test: no Python 3.13 on this machine (python3.13 or pyenv): SKIPPING the Blender $* tier only. Install Python 3.13 or pass PYTHON313=/path/to/python3.13 to run it."; \
	else \
	  $(MAKE) --no-print-directory .venv-bpy$*/.installed && \
	  ANTHROPOSE_EXTENSION_ZIP=$$(ls $(CURDIR)/dist/anthropose-*-linux_x64.zip | tail -1) .venv-bpy$*/bin/python -m pytest -q -p no:cacheprovider tests/blender; \
	fi

bench: $(STAMP)
	$(PY) -m benchmarks

extension: $(STAMP)
	$(PY) tools/build_extension.py

clean:
	rm -rf $(VENV) $(addprefix .venv-bpy,$(BLENDER_TIERS)) dist build reports .pytest_cache
