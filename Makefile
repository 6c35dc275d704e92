# Set-up and the project's two jobs. Everything installs into .venv, from the project's own files.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test test-fast lint train install clean

# The CPU build of torch, pinned: a bare torch requirement would pull a CUDA build of several GB.
TORCH := torch==2.13.0

# uv installs the rest in parallel (26 s against pip's 68 s on 2 cores, 2026-12-25), compiled to
# bytecode as pip does, holding torch to the build pip installed; pip if uv cannot be had.
$(STAMP): pyproject.toml
	@ldconfig -p | grep -q 'libEGL.so.1' || { apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet '$(TORCH)'
	$(BIN)/pip install --quiet uv && $(BIN)/uv pip install --python $(BIN)/python --quiet --compile-bytecode '$(TORCH)' -e '.[test]' \
		|| $(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

PYTEST := MUJOCO_GL=egl $(BIN)/python -m pytest
# Two workers (one per core of the machines this runs on), each taking whole test files, so that
# a file's module fixtures (a trained run, a calibration fit) are made once.
PARALLEL := -n 2 --dist loadfile

## test: create .venv if needed, install the project with its test extras, run the test suite
## (on two workers; the tests marked realtime after them, alone)
test: $(STAMP)
	$(PYTEST) $(PARALLEL) -m "not realtime"
	$(PYTEST) -m realtime

## test-fast: the suite without the tests marked slow (trainings, fits, Ray, installs, fuzzing,
## real-time pty runs): a contributor's loop
test-fast: $(STAMP)
	$(PYTEST) $(PARALLEL) -m "not slow" -q

## lint: ruff, and the import contracts of pyproject.toml (imports point downwards only, no cycles)
lint: $(STAMP)
	$(BIN)/ruff check xgo_gym train tests fuzz envs
	$(BIN)/lint-imports

## train: the main job: train the default task (XGO/RiderBalance-v1) in simulation with PPO,
## evaluate the policy against the scripted baseline on the scenario suite, print the table
train: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python train/main_job.py $(TRAIN_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
