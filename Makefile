# The two commands of the README: `make demo` (quick CPU training + evaluation) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: demo test install bench clean

$(BIN)/vtdex: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	# torch/torchvision first: these versions come from local disk on the project machines
	$(BIN)/pip install -q "torch==2.14.1" "torchvision==0.29.1"
	$(BIN)/pip install -q -e ".[test]"
	touch $(BIN)/vtdex

install: $(BIN)/vtdex

demo: $(BIN)/vtdex
	$(BIN)/vtdex train --task bottle_cap --method t --preset quick --seed 0 --out runs/demo
	$(BIN)/vtdex eval runs/demo --split both --episodes 10

test: $(BIN)/vtdex
	$(BIN)/python -m pytest -q

bench: $(BIN)/vtdex
	$(BIN)/python benchmarks/sim_throughput.py

clean:
	rm -rf runs/demo
