# Everything starts from a fresh virtual environment: `make demo` and `make test` need nothing else.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv lock demo test lint typecheck pytest bench browser clean

LOCK := requirements/lock.txt
UV := $(BIN)/uv
# The torch CPU wheel lies on this project's machines; elsewhere name an index that has it, e.g.
# `make test TORCH_SOURCE='--extra-index-url https://download.pytorch.org/whl/cpu'`.
TORCH_SOURCE ?= $(if $(wildcard /opt/wheels/torch-2.13.0+cpu-*.whl),--find-links /opt/wheels)
# Exactly the lock: every package pinned and hash-checked, nothing resolved at install time.
$(STAMP): $(LOCK) requirements/uv.txt pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --require-hashes --no-deps -r requirements/uv.txt
	$(UV) pip sync -q --python $(BIN)/python --require-hashes $(TORCH_SOURCE) $(LOCK)
	$(UV) pip install -q --python $(BIN)/python --no-deps --no-build-isolation -e .
	touch $(STAMP)

$(UV):
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --require-hashes --no-deps -r requirements/uv.txt

# `make lock` re-resolves after a pyproject change, keeping every pin that still fits;
# `make lock UPGRADE=1` moves every package to its newest release (then run make test).
LOCK_TARGET := --python-version 3.11 --python-platform x86_64-manylinux_2_28 --generate-hashes \
	--custom-compile-command 'make lock' $(if $(UPGRADE),--upgrade)
lock: $(UV)
	$(UV) pip compile -q pyproject.toml requirements/build.in requirements/uv.in --all-extras $(LOCK_TARGET) \
	  $(TORCH_SOURCE) -c requirements/constraints.txt -o $(LOCK)
	$(UV) pip compile -q requirements/uv.in $(LOCK_TARGET) -o requirements/uv.txt

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/walkit-data demo

browser:
	@command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1 || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null)

lint: $(STAMP)
	$(BIN)/ruff check src tests bench

typecheck: $(STAMP)
	$(BIN)/mypy --strict src

pytest: $(STAMP) browser
	$(BIN)/pytest

test: lint typecheck pytest

# `make bench` runs the quick set; `make bench BENCH="sync label_qc --full"` picks (python -m bench --list).
BENCH ?=
bench: $(STAMP)
	$(BIN)/python -m bench $(BENCH)

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .mypy_cache .ruff_cache
