#!/usr/bin/env bash
# Sets up .venv and runs the linter and the test suite.
set -euo pipefail
cd "$(dirname "$0")"
scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest "$@"
