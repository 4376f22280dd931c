#!/usr/bin/env bash
# Sets up .venv and runs the linter and the test suite, on one pytest-xdist worker per core (files stay
# whole on a worker and are handed out in the order of tests/conftest.py, the longest first; each
# worker's torch and BLAS use one thread, so that the workers do not contend).
set -euo pipefail
cd "$(dirname "$0")"
scripts/setup.sh
.venv/bin/ruff check .
OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} .venv/bin/python -m pytest -n auto --dist loadfile --no-loadscope-reorder "$@"
