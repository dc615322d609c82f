#!/usr/bin/env bash
# Set up .venv with servo-rt installed editable (C core compiled) and its test/plot extras.
# Idempotent: does nothing when pyproject.toml and csrc/ are unchanged since the last run.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "servo-rt needs Python >= 3.11 (found: $("$PYTHON" --version 2>&1)); set PYTHON=..." >&2
    exit 1
fi
if ! command -v cc >/dev/null && ! command -v gcc >/dev/null; then
    echo "servo-rt compiles its C core: install a C compiler (apt-get install build-essential)" >&2
    exit 1
fi
stamp=.venv/.servo-rt-stamp
want=$(cat pyproject.toml setup.py csrc/*.h csrc/*.c csrc/build_core.py | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && .venv/bin/python -c 'import servo_rt._core' 2>/dev/null; then
    exit 0
fi
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
echo "servo-rt: installing into .venv (numpy, cffi, python-can, canopen, matplotlib, pytest ...)" >&2
.venv/bin/python -m pip install -q --upgrade pip >&2
.venv/bin/python -m pip install -q -e '.[dev]' >&2
echo "$want" > "$stamp"
