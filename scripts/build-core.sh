#!/usr/bin/env bash
# Rebuild the C core (csrc/) in place into src/servo_rt/ for development.
# Serialised with a lock so that parallel rebuilds do not trample each other.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
exec flock /tmp/servo-rt-build.lock "$PY" csrc/build_core.py
