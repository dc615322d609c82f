"""hil/vm.py: a virtme-ng VM with real SocketCAN on vcan0, candump recording, status and output.

Each VM test boots its own VM (about 15-25 s here under TCG). Skipped when not root or when
vng, qemu-system-x86_64 or a /boot kernel is missing (hil/setup-ci.sh installs them).
"""

from __future__ import annotations

import json
import os
import re
import sys
import textwrap
from pathlib import Path

import pytest
from vm import VMError, missing_vm_tools, run_in_vm, vm_available

_ok, _why = vm_available()
needs_vm = pytest.mark.skipif(not _ok, reason=_why)
VM_TIMEOUT = 600.0  # boot + run + teardown bound on a slow, shared 2-core machine
GUEST_ENV = {"PYTHONDONTWRITEBYTECODE": "1"}
REPO = Path(__file__).resolve().parents[2]

GUEST_CAN = textwrap.dedent("""
    import json, os, sys
    import can
    out = {}
    tx = can.Bus(interface="socketcan", channel="vcan0")
    rx = can.Bus(interface="socketcan", channel="vcan0")
    try:
        tx.send(can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"),
                            is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x1ABCDE0F, data=b"\\x01", is_extended_id=True))
        got = [rx.recv(10.0) for _ in range(2)]
        out["received"] = [[m.arbitration_id, m.is_extended_id, bytes(m.data).hex()]
                           if m is not None else None for m in got]
    finally:
        tx.shutdown(); rx.shutdown()
    out["python"] = sys.executable
    out["uname"] = os.uname().release
    try:
        import servo_rt
        out["servo_rt"] = servo_rt.__file__
    except Exception as e:
        out["servo_rt"] = "import failed: %r" % (e,)
    try:
        open(os.path.join(sys.argv[2], ".hil-write-probe"), "w").close()
        out["repo_writable"] = True
    except OSError:
        out["repo_writable"] = False
    with open(sys.argv[1], "w") as f:
        json.dump(out, f)
""")


def _processes_mentioning(text: str) -> list[str]:
    found = []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != os.getpid():
            try:
                cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if text in cmd:
                found.append(f"{d}: {cmd}")
    return found


def test_missing_kernel_and_vng_are_named() -> None:
    missing = missing_vm_tools(kernel="/nonexistent/vmlinuz-0", vng="/nonexistent/vng")
    text = "; ".join(missing)
    assert "kernel /nonexistent/vmlinuz-0 does not exist" in text
    assert "vng at /nonexistent/vng" in text and "pip install virtme-ng" in text
    with pytest.raises(VMError, match="missing: .*vng at /nonexistent/vng"):
        run_in_vm("true", "/tmp/unused-hil-rwdir", vng="/nonexistent/vng")


@pytest.mark.vm
@needs_vm
def test_socketcan_frames_on_vcan0_are_received_and_recorded_by_candump(tmp_path: Path) -> None:
    script = tmp_path / "guest_can.py"
    script.write_text(GUEST_CAN)
    result_file = tmp_path / "result.json"
    r = run_in_vm([sys.executable, str(script), str(result_file), str(REPO)], rwdir=tmp_path,
                  timeout=VM_TIMEOUT, env=GUEST_ENV, cwd=REPO)
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    res = json.loads(result_file.read_text())
    assert res["received"] == [[0x123, False, "deadbeef"], [0x1ABCDE0F, True, "01"]]
    assert res["uname"] != os.uname().release  # a real, other kernel (with CAN)
    assert res["python"] == sys.executable  # the project's venv, as seen from the host
    assert res["servo_rt"].startswith(str(REPO)), res["servo_rt"]
    # only rwdir reaches the host: a write elsewhere either fails in the guest or lands in
    # the guest's own overlay (virtme puts one over /tmp), never in the host's files
    probe = REPO / ".hil-write-probe"
    assert not probe.exists(), "the guest wrote into the host's repository"
    lines = r.candump_lines()
    frames = [re.sub(r"^\(\d+\.\d+\) ", "", ln) for ln in lines]
    assert frames == ["vcan0 123#DEADBEEF", "vcan0 1ABCDE0F#01"], lines


@pytest.mark.vm
@needs_vm
def test_exit_status_stdout_and_stderr_come_back(tmp_path: Path) -> None:
    r = run_in_vm("echo to-out; echo to-err >&2; ip -o link show vcan0; exit 7", rwdir=tmp_path,
                  timeout=VM_TIMEOUT, candump=False)
    assert r.returncode == 7 and r.booted and not r.timed_out
    assert "to-out" in r.stdout and "vcan0" in r.stdout and "UP" in r.stdout
    assert "to-err" in r.stderr
    assert r.candump_log is None


@pytest.mark.vm
@needs_vm
def test_timeout_kills_the_whole_vm(tmp_path: Path) -> None:
    r = run_in_vm("sleep 600", rwdir=tmp_path, timeout=3.0)
    assert r.timed_out and r.returncode == 124
    assert _processes_mentioning(str(tmp_path)) == []  # qemu's argv names the rwdir
