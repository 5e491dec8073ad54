# Two entry points on a fresh machine: `make run` (train BSAC on FreeFloating) and `make test`.
# Each creates .venv on first use. torch is installed first, pinned, so that pip takes the
# CPU build instead of resolving a multi-GB CUDA build.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH ?= torch==2.13.0
ARGS ?=
# the learner `make run` trains (recipes/preset/<PRESET>.yaml): crossq (CrossQ critics and a
# Polyak-averaged actor, 40k env steps), paper (the recipe's defaults, 100k) or smoke
PRESET ?= crossq

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q "$(TORCH)"
	$(BIN)/python -m pip install -q -e ".[dev]" --config-settings editable_mode=compat
	touch $@

# the docs extra on top of the dev install (its own stamp, so `make test` does not need it)
$(BIN)/.installed-docs: $(BIN)/.installed pyproject.toml
	$(BIN)/python -m pip install -q -e ".[docs]" --config-settings editable_mode=compat
	touch $@

.PHONY: install run test bench docs
install: $(BIN)/.installed

run: $(BIN)/.installed
	MUJOCO_GL=egl $(BIN)/python recipes/bsac_freefloating.py +preset=$(PRESET) $(ARGS)

test: $(BIN)/.installed
	MUJOCO_GL=egl $(BIN)/python -m pytest -q -n 2 --dist worksteal tests

# the documentation site, into docs/_build/html: the API reference from the docstrings, the
# pages of docs/, and the tutorials of docs/gallery_src executed (warnings are errors)
docs: $(BIN)/.installed-docs
	MUJOCO_GL=egl MPLBACKEND=agg $(BIN)/python -m sphinx -b html -W --keep-going -q docs docs/_build/html
	touch docs/_build/.built

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/env_throughput.py
	$(BIN)/python benchmarks/transform_overhead.py
	$(BIN)/python benchmarks/update_throughput.py
