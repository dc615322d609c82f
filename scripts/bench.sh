#!/usr/bin/env bash
# Benchmarks side by side with their baselines; tables on stdout, JSON in out/bench/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
export BENCH_RESULTS=${BENCH_RESULTS:-out/bench}
exec .venv/bin/python -m pytest bench -s -q --benchmark-enable -p no:cacheprovider "$@"
