#!/bin/sh
# Regenerate the bundled bags (deterministic; ~1-2 min). Run from the repository root.
set -e
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
exec "$PY" -m flexmanip_estimator.sim.make_bags "$@"
