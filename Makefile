# One-command set-up: `make reproduce` (the main job) and `make test` each build .venv first if needed.
# Python 3.12 is taken from PATH, else from pyenv (lerobot 0.6.x needs >= 3.12).
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export HF_HUB_OFFLINE ?= 1
export OMP_NUM_THREADS ?= 2

.PHONY: setup reproduce test test-all bench lint

setup: $(STAMP)

$(STAMP): pyproject.toml
	@PY312=$$(command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys; assert sys.version_info[:2]==(3,12)' 2>/dev/null && echo python3.12); \
	if [ -z "$$PY312" ] && command -v pyenv >/dev/null 2>&1; then \
	  V=$$(pyenv versions --bare | grep -E '^3\.12(\.|$$)' | tail -n 1); \
	  [ -n "$$V" ] && PY312="$$(pyenv root)/versions/$$V/bin/python3.12"; fi; \
	if [ -z "$$PY312" ]; then echo "error: Python 3.12 not found (on PATH or via pyenv); lerobot 0.6 needs it" >&2; exit 1; fi; \
	echo "using $$PY312"; \
	[ -x $(PY) ] || $$PY312 -m venv $(VENV)
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

reproduce: $(STAMP)
	$(VENV)/bin/lerobot-lhi reproduce --preset=quick --output_dir=outputs/quick

# two workers (pytest-xdist), a module each at a time: on a 2-core machine much of the suite's time is process
# start-up (a lerobot-train / lerobot-eval process spends ~13 s of CPU importing LeRobot), which one core cannot overlap
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# LeRobot's lint habits: pyproject.toml's [tool.ruff] (also the pre-commit hook)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

bench: $(STAMP)
	for b in benchmarks/*.py; do $(PY) $$b; done
