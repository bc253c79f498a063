# Everything starts from a fresh virtual environment: `make demo` and `make test` need nothing else.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The real LeRobot (tests/exports/test_lerobot_real.py) in an environment of its own, locked like
# the main one (requirements/lerobot.in): it needs torchvision, which does not import beside the CPU
# torch 2.13.0 above.
LEROBOT_VENV := .venv-lerobot
LEROBOT_BIN := $(LEROBOT_VENV)/bin
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
LEROBOT_LOCK := requirements/lerobot-lock.txt
# torch 2.14.1, torchvision 0.29.1 and their CUDA libraries lie on this project's machines (the same
# files as PyPI's, so the lock's hashes hold); elsewhere uv downloads them (about 3 GB).
LEROBOT_TORCH_SOURCE ?= $(if $(wildcard /opt/pypi-more/files/torch-2.14.1-*.whl),--find-links /opt/pypi-more/files)
# FFmpeg's shared libraries (Debian 12's FFmpeg 5.1), which torchcodec loads to decode videos.
FFMPEG_LIBS := libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8

.PHONY: venv lock demo test test-fast lint typecheck pytest test-lerobot lerobot-venv ffmpeg-libs bench browser clean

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
	# The lerobot environment: every package it shares with the main lock at the main lock's version.
	mkdir -p build && grep -E '^[A-Za-z0-9][^ ]*==' $(LOCK) | sed 's/ .*//' | grep -v '^torch==' > build/lerobot-shared-pins.txt
	$(UV) pip compile -q pyproject.toml requirements/build.in requirements/lerobot.in --extra dev --extra hf \
	  --extra export $(LOCK_TARGET) $(LEROBOT_TORCH_SOURCE) -c build/lerobot-shared-pins.txt -o $(LEROBOT_LOCK)
	$(UV) pip compile -q requirements/lerobot-nodeps.in --no-deps $(LOCK_TARGET) -o requirements/lerobot-nodeps.txt

venv: $(STAMP)

# Exactly its lock, like the main venv, then lerobot itself from its hashed no-deps file.
$(LEROBOT_STAMP): $(LEROBOT_LOCK) requirements/lerobot-nodeps.txt requirements/uv.txt pyproject.toml | $(UV)
	test -x $(LEROBOT_BIN)/python || $(PYTHON) -m venv $(LEROBOT_VENV)
	$(UV) pip sync -q --python $(LEROBOT_BIN)/python --require-hashes $(LEROBOT_TORCH_SOURCE) $(LEROBOT_LOCK)
	$(UV) pip install -q --python $(LEROBOT_BIN)/python --no-deps --no-build-isolation -e .
	$(UV) pip install -q --python $(LEROBOT_BIN)/python --no-deps --require-hashes -r requirements/lerobot-nodeps.txt
	touch $(LEROBOT_STAMP)

ffmpeg-libs:
	@ldconfig -p | grep -q 'libavcodec\.so\.59' || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(FFMPEG_LIBS) >/dev/null)

lerobot-venv: $(LEROBOT_STAMP) ffmpeg-libs

demo: $(STAMP)
	$(BIN)/walkit-data demo

browser:
	@command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1 || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null)

# lint-imports: the layers and the acyclic packages of pyproject.toml's [tool.importlinter].
lint: $(STAMP)
	$(BIN)/ruff check src tests bench
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy --strict src

# The suite in 2 processes (pytest-xdist): 12 min instead of 17 on a 2-core machine; then the
# timing-sensitive tests (marked serial: connect timeouts, Ctrl-C mid-task) alone.
PYTEST_WORKERS ?= 2
pytest: $(STAMP) browser
	$(BIN)/pytest -n $(PYTEST_WORKERS) -m "not serial"
	$(BIN)/pytest -m serial

# The fast lane while working: the same two passes without the tests marked slow (the long
# end-to-end runs). `make test` still runs everything.
test-fast: $(STAMP) browser
	$(BIN)/pytest -n $(PYTEST_WORKERS) -m "not serial and not slow"
	$(BIN)/pytest -m "serial and not slow"

test-lerobot: lerobot-venv
	$(LEROBOT_BIN)/pytest tests/exports/test_lerobot_real.py

# make test runs the real LeRobot's tests too, in their own locked environment (6.7 GB, from
# this machine's disk or about 3 GB of downloads elsewhere); `make test LEROBOT=0` leaves them out.
LEROBOT ?= 1
test: lint typecheck pytest $(if $(filter 1,$(LEROBOT)),test-lerobot)

# `make bench` runs the quick set; `make bench BENCH="sync label_qc --full"` picks (python -m bench --list).
BENCH ?=
bench: $(STAMP)
	$(BIN)/python -m bench $(BENCH)

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) build dist src/*.egg-info .pytest_cache .mypy_cache .ruff_cache \
	  .import_linter_cache
