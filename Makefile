# Set-up, code generation, tests. `make test` does everything from a fresh clone.
PY      ?= python3
VENV    ?= .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed

.PHONY: venv codegen test test-fast swingup reproduce bench clean

venv: $(STAMP)
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

codegen: venv
	$(VPY) -m codegen

# pytest on two workers (pytest-xdist; JOBS=1: one process)
JOBS    ?= 2
PYTEST  := $(VPY) -m pytest -q -rs --durations=15 $(if $(filter 1,$(JOBS)),,-n $(JOBS) --dist worksteal)

test: codegen
	$(VPY) -m codegen check
	$(PYTEST)

# the suite without the tests marked slow (closed loops, campaigns, packaging): under 3 minutes
test-fast: codegen
	$(VPY) -m codegen check
	$(PYTEST) -m "not slow"

swingup: codegen
	$(VPY) -m ddp_runtime swingup --robot pendubot --method boxqp --out results/pendubot_boxqp
	$(VPY) -m ddp_runtime swingup --robot acrobot --method boxqp --out results/acrobot_boxqp

reproduce: codegen
	$(VPY) -m ddp_runtime reproduce --out results/reproduce

bench: codegen
	$(VPY) -m ddp_runtime bench --out results/bench

clean:
	rm -rf generated/*.c generated/*.h generated/*.so generated/manifest.json generated/sweep_manifest.json results
