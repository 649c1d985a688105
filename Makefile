# Two commands do all the set-up on a fresh machine with Python 3 and make:
#   make demo   fly the full service graph through a simulated forest
#   make test   run the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: demo test test-fast bench results lint format clean compose-test jetson-test

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[sim,view,dev]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/foam demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow and not integration"

bench: $(STAMP)
	$(BIN)/python benchmarks/perception.py --json runs/bench/perception.json
	$(BIN)/python benchmarks/simulator.py --json runs/bench/sim.json
	$(BIN)/python benchmarks/latency.py --json runs/bench/latency.json
	$(BIN)/python benchmarks/zenoh_shm.py --json runs/bench/zenoh_shm.json

# flies the published cells at the current commit (hours on 2 cores; it resumes) and
# writes docs/results.md from them
results: $(STAMP)
	$(BIN)/python benchmarks/results.py

# not part of `make test`: builds both images and flies the compose mission on a real
# Docker engine it starts itself (as root; see docs/deploy.md for its time)
compose-test: $(STAMP)
	$(BIN)/python deploy/docker/compose_test.py

# not part of `make test`: boots the systemd units on an emulated arm64 Debian (debootstrap,
# qemu-user-static, systemd-nspawn; as root) and checks them (see docs/deploy.md)
jetson-test: $(STAMP)
	$(BIN)/python deploy/jetson/jetson_test.py

lint: $(STAMP)
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
