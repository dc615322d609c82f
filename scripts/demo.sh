#!/usr/bin/env bash
# The main job: set up .venv if needed, then run `servo-rt demo` (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
exec .venv/bin/servo-rt demo "$@"
