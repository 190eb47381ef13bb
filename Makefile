# tubeloc: the two commands the README names.
#   make demo   create .venv if missing, install, run the demo (synthetic route, all baselines)
#   make test   same setup, then the whole test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed
DEMO   ?= demo_out

.PHONY: demo test install lint bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first, pinned: that CPU build is on this machine's disk; anything that pulls torch in
# before it would fetch a multi-GB CUDA build.
$(STAMP): pyproject.toml | $(PY)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[dev,deep,inpaint,maps,ray,fast]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/tubeloc synth route --preset small --out $(DEMO)/route --overwrite
	$(VENV)/bin/tubeloc eval --manifest $(DEMO)/route/manifest.toml --pair reference:night_stops \
		--methods fmpr,nn,seqslam,ablem --tolerance 2,5 --out $(DEMO)/eval --overwrite
	@echo "report: $(DEMO)/eval/report.html"

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) benchmarks/matcher_timing.py
	$(PY) benchmarks/quality.py

clean:
	rm -rf $(DEMO) .pytest_cache .ruff_cache .mypy_cache
