# The two commands of the README: `make demo` (quick CPU training + evaluation) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: demo test install bench clean

LOCK := requirements.lock

# Installs come from the lock file (exact versions, torch 2.14.1 from local disk on the project
# machines); the package itself is installed editable without resolving anything again.
$(BIN)/vtdex: pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -r $(LOCK)
	$(BIN)/pip install -q --no-deps -e .
	touch $(BIN)/vtdex

install: $(BIN)/vtdex

demo: $(BIN)/vtdex
	$(BIN)/vtdex train --task bottle_cap --method t --preset quick --seed 0 --out runs/demo
	$(BIN)/vtdex eval runs/demo --split both --episodes 10

test: $(BIN)/vtdex
	$(BIN)/python -m pytest -q

# MuJoCo Warp back end against C MuJoCo on Warp's CPU device (kernels compile on the first run).
.PHONY: test-gpu-parity
test-gpu-parity: $(BIN)/vtdex
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -s -m warp tests/test_warp_parity.py tests/test_warp_backend.py tests/test_device_env.py tests/test_device_train.py tests/test_device_camera.py

bench: $(BIN)/vtdex
	$(BIN)/python benchmarks/sim_throughput.py

clean:
	rm -rf runs/demo
