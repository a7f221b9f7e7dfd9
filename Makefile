# warpick: `make demo` runs the main job on the bundled parts, `make test` runs the test suite.
# Each creates .venv when it is missing (torch's CPU build first, then warpick with its test extra).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python

# Every cache lives in git-ignored folders of the checkout, so reruns and CI reuse them.
export WARP_CACHE_PATH   ?= $(CURDIR)/.cache/warp
export WARPICK_CACHE_DIR ?= $(CURDIR)/.cache/warpick
export MPLCONFIGDIR      ?= $(CURDIR)/.cache/matplotlib

.PHONY: demo test parts clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@

DEMO_PARTS := data/parts/hex_prism.obj data/parts/hex_nut.obj data/parts/l_bracket.obj data/parts/pipe_tee.obj

demo: $(VENV)/.installed
	$(VENV)/bin/warpick decompose data/parts/*.obj --out out/demo/decomposition.json --preview out/demo/preview.png
	$(VENV)/bin/warpick simulate --parts $(DEMO_PARTS) --part-count 12 --piles 4 --trials-per-pile 8 \
		--out out/demo/trials.mcap --overwrite
	$(VENV)/bin/warpick inspect out/demo/trials.mcap --png out/demo/pile.png

test: $(VENV)/.installed
	$(PY) -m pytest -q

# Regenerate the bundled parts from data/parts/make_parts.py.
parts: $(VENV)/.installed
	$(PY) data/parts/make_parts.py

clean:
	rm -rf out .cache .pytest_cache
