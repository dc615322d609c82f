#!/usr/bin/env bash
# Smoke test of the HIL VM: boot, vcan0 up, cansend + candump, python-can socketcan from VENV.
#   bash hil/vm-smoke.sh [VENV]        # VENV defaults to <repo>/.venv; exit 0 = all good
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/.." && pwd)
venv=$(cd "${1:-$repo/.venv}" && pwd)
py=${PYTHON:-python3}
out=$(mktemp -d /tmp/hil-vm-smoke.XXXXXX)
trap 'rm -rf "$out"' EXIT

"$py" "$here/vm.py" --check
start=$SECONDS
set +e
"$py" "$here/vm.py" --rwdir "$out" --timeout "${HIL_SMOKE_TIMEOUT:-600}" --cwd "$repo" \
    --env PYTHONDONTWRITEBYTECODE=1 -- "
set -e
uname -r
ip -o link show vcan0
cansend vcan0 123#DEADBEEF
'$venv/bin/python' -c '
import can
with can.Bus(interface=\"socketcan\", channel=\"vcan0\") as tx, can.Bus(interface=\"socketcan\", channel=\"vcan0\") as rx:
    tx.send(can.Message(arbitration_id=0x181, data=b\"\x01\x02\", is_extended_id=False))
    m = rx.recv(10)
    assert m is not None and m.arbitration_id == 0x181, m
    print(\"python-can socketcan ok:\", m)
'
"
rc=$?
set -e
echo "--- candump.log"
cat "$out/candump.log" 2>/dev/null || echo "(none)"
if [[ $rc -ne 0 ]]; then
    echo "vm-smoke: FAILED (exit $rc) after $((SECONDS - start)) s" >&2
    exit "$rc"
fi
grep -q 'vcan0 123#DEADBEEF' "$out/candump.log" && grep -q 'vcan0 181#0102' "$out/candump.log" || {
    echo "vm-smoke: FAILED: candump did not record both frames" >&2; exit 1; }
echo "vm-smoke: ok in $((SECONDS - start)) s (boot + run + teardown)"
