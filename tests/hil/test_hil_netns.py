"""hil/netns.py: a private namespace with only lo, udp_multicast inside it, and cleanup.

Every udp_multicast bus here is opened inside a namespace that the test created (never in the
root namespace). UDP may drop a frame, so senders retry a few times.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import netns
import pytest
from netns import UDP_MULTICAST_CHANNEL, NetNamespace, NetnsError, netns_available

HIL_DIR = Path(netns.__file__).resolve().parent
_ok, _why = netns_available()
needs_netns = pytest.mark.skipif(not _ok, reason=_why)
pytestmark = pytest.mark.netns

ECHO = textwrap.dedent(f"""
    import can, sys
    bus = can.Bus(interface="udp_multicast", channel="{UDP_MULTICAST_CHANNEL}")
    print("ready", flush=True)
    try:
        while True:
            m = bus.recv(30)
            if m is None:
                sys.exit(3)
            if m.arbitration_id == 0x080:  # SYNC -> answer like a drive's TPDO1
                bus.send(can.Message(arbitration_id=0x181, data=bytes(m.data) + b"\\x37",
                                     is_extended_id=False))
            if m.arbitration_id == 0x000:  # NMT: stop
                break
    finally:
        bus.shutdown()
""")

MASTER = textwrap.dedent(f"""
    import can, sys
    bus = can.Bus(interface="udp_multicast", channel="{UDP_MULTICAST_CHANNEL}")
    try:
        for attempt in range(10):
            bus.send(can.Message(arbitration_id=0x080, data=bytes([attempt]), is_extended_id=False))
            m = bus.recv(2.0)
            while m is not None and m.arbitration_id != 0x181:
                m = bus.recv(2.0)
            if m is not None:
                print("reply", hex(m.arbitration_id), bytes(m.data).hex(), flush=True)
                bus.send(can.Message(arbitration_id=0x000, data=b"\\x02\\x00",
                                     is_extended_id=False))
                sys.exit(0)
        sys.exit(4)
    finally:
        bus.shutdown()
""")


def _ns_inode(pid: int | str = "self") -> int:
    return os.stat(f"/proc/{pid}/ns/net").st_ino


def _pids_in_netns(inode: int) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                if os.stat(f"/proc/{d}/ns/net").st_ino == inode:
                    pids.append(int(d))
            except OSError:
                pass
    return pids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_not_root_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    with pytest.raises(NetnsError, match="needs root"):
        NetNamespace().start()


def test_popen_outside_with_block_is_a_clear_error() -> None:
    with pytest.raises(NetnsError, match="not open"):
        NetNamespace().popen(["true"])


@needs_netns
def test_namespace_has_only_loopback_with_multicast_route() -> None:
    with NetNamespace() as ns:
        assert ns.inode != _ns_inode()
        links = ns.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
        assert [ln.split(":")[1].strip() for ln in links.splitlines()] == ["lo"]
        assert "MULTICAST" in links and "UP" in links
        routes = ns.run(["ip", "route"], capture_output=True, text=True, check=True).stdout
        assert "224.0.0.0/4 dev lo" in routes
        # no route to anywhere else: nothing sent inside can leave the machine
        r = ns.run(["ip", "route", "get", "192.0.2.1"], capture_output=True, text=True)
        assert r.returncode != 0 and "unreachable" in r.stderr.lower()


@needs_netns
def test_two_udp_multicast_buses_in_this_process_exchange_a_frame() -> None:
    import can

    with NetNamespace() as ns:
        with ns.inside():
            assert _ns_inode("thread-self") == ns.inode
            a = can.Bus(interface="udp_multicast", channel=UDP_MULTICAST_CHANNEL)
            b = can.Bus(interface="udp_multicast", channel=UDP_MULTICAST_CHANNEL)
        assert _ns_inode("thread-self") != ns.inode
        try:
            got = None
            for _ in range(5):
                a.send(can.Message(arbitration_id=0x123, data=b"\xde\xad\xbe\xef",
                                   is_extended_id=False))
                got = b.recv(2.0)
                if got is not None:
                    break
            assert got is not None
            assert (got.arbitration_id, bytes(got.data)) == (0x123, b"\xde\xad\xbe\xef")
        finally:
            a.shutdown()
            b.shutdown()


@needs_netns
def test_two_processes_exchange_frames_like_plant_and_master() -> None:
    with NetNamespace() as ns:
        plant = ns.popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True)
        assert plant.stdout is not None
        assert plant.stdout.readline().strip() == "ready"
        master = ns.run([sys.executable, "-c", MASTER], timeout=60, capture_output=True,
                        text=True)
        assert master.returncode == 0, master.stderr
        line = master.stdout.strip().splitlines()[-1]
        tag, cob, data = line.split()
        assert (tag, cob) == ("reply", "0x181") and data.endswith("37") and len(data) == 4
        assert plant.wait(30) == 0


@needs_netns
def test_close_stops_every_process_and_the_namespace() -> None:
    with NetNamespace(grace=1.0) as ns:
        inode = ns.inode
        assert inode is not None
        sleeper = ns.popen(["sleep", "300"])
        stubborn = ns.popen(["sh", "-c", "trap '' TERM; sleep 300 & wait"])
        # a grandchild in its own session: only the holder's sweep can find it
        ns.run(["sh", "-c", "setsid sleep 301 >/dev/null 2>&1 < /dev/null &"], timeout=10)
        deadline = time.monotonic() + 10
        while len(_pids_in_netns(inode)) < 4 and time.monotonic() < deadline:
            time.sleep(0.05)
    assert sleeper.returncode is not None and stubborn.returncode is not None
    assert _pids_in_netns(inode) == []


@needs_netns
def test_holder_sweeps_the_namespace_when_its_owner_is_killed(tmp_path: Path) -> None:
    owner_src = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(HIL_DIR)!r})
        from netns import NetNamespace
        ns = NetNamespace(grace=1.0).__enter__()
        p = ns.popen(["sleep", "300"])
        print(p.pid, ns.inode, flush=True)
        time.sleep(300)
    """)
    owner = subprocess.Popen([sys.executable, "-c", owner_src], stdout=subprocess.PIPE,
                             text=True)
    assert owner.stdout is not None
    pid_s, inode_s = owner.stdout.readline().split()
    sleeper, inode = int(pid_s), int(inode_s)
    assert _alive(sleeper)
    owner.send_signal(signal.SIGKILL)
    owner.wait()
    deadline = time.monotonic() + 30  # a bound, not a timing assertion
    while (_alive(sleeper) or _pids_in_netns(inode)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(sleeper)
    assert [p for p in _pids_in_netns(inode) if _alive(p)] == []


@needs_netns
def test_cli_runs_background_and_foreground_and_returns_status() -> None:
    cli = [sys.executable, str(HIL_DIR / "netns.py")]
    r = subprocess.run(
        [*cli, "--bg", shlex.join([sys.executable, "-c", ECHO]), "--", sys.executable, "-c", MASTER],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "reply 0x181" in r.stdout
    r = subprocess.run([*cli, "--", "sh", "-c", "exit 7"], capture_output=True, timeout=60,
                       check=False)
    assert r.returncode == 7
    r = subprocess.run([*cli, "--timeout", "1", "--", "sleep", "60"], capture_output=True,
                       text=True, timeout=60, check=False)
    assert r.returncode == 124 and "timed out" in r.stderr
