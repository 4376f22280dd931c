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
  # torch is pinned (pyproject.toml) so that this machine takes its local CPU wheel
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-compile -e '.[test]' \
    2> >(grep -v "^WARNING: Location" >&2)
  # the bytecode, compiled on every core (pip compiles on one); it must be written here: where
  # PYTHONDONTWRITEBYTECODE is set, Python would otherwise compile torch again in every process. A file
  # that does not compile (some packages ship such test data) fails its import alone, as it would anyway.
  .venv/bin/python -m compileall -q -j 0 .venv/lib/python3*/site-packages > /dev/null || true
  echo "$want" > "$stamp"
fi
