#!/usr/bin/env bash
# Creates .venv (Python 3.11) and installs cnmp with its test tools; a no-op when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.cnmp-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  # torch is pinned (pyproject.toml) so that this machine takes its local CPU wheel; --no-compile: Python
  # compiles the modules that are imported when they first are, not torch's thousands up front
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-compile -e '.[test]' \
    2> >(grep -v "^WARNING: Location" >&2)
  echo "$want" > "$stamp"
fi
