#!/usr/bin/env bash
# Thin wrapper: run a command in the virtme-ng VM with vcan0 up and candump recording.
#   hil/run-in-vm.sh --rwdir out [--timeout 600] [--no-candump] [--env K=V]... -- COMMAND [ARG...]
#   hil/run-in-vm.sh --check          # say what is missing (exit 1) or "vm: ok"
# See hil/vm.py (stdlib only; any python3 >= 3.9 runs it) and hil/README.md.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
exec "${PYTHON:-python3}" "$here/vm.py" "$@"
