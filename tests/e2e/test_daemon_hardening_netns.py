"""Issue 13, item 3 (parts): a daemon killed mid-move, and control-socket floods, end to end
over udp_multicast in a private network namespace (needs root).

1. **SIGKILL mid-move, SYNC goes on** (another node produces SYNC, as a separate SYNC master
   would): the drive's own RPDO watchdog (0x2011, in SYNC cycles) removes the torque. The test
   reads 0x2011 back from the drive by SDO, produces the SYNCs itself in lockstep (one SYNC,
   wait for the drive's answer) and measures from the drive's log (``servo-rt plant --log``,
   one row per SYNC) the SYNCs from the last one the daemon sent to the first row with zero
   torque: exactly 0x2011 + 1 (the drive faults when more than 0x2011 SYNCs in a row came
   without an RPDO), one more if the kill fell between the daemon's RPDO and its SYNC.
2. **SIGKILL mid-move, nothing on the bus after it** (the daemon was the SYNC producer): the
   drive's SYNC watchdog (0x2010) faults it: EMCY 0x8700 on the bus, its next log row in
   FAULT with zero torque. Wall time, so it is printed, never asserted.
   In both: the recording's journal (``run.npz.part``) is readable after the kill, ticks
   0, 1, 2, ... with no gap, at most the last chunk (about a second) lost, and
   ``servo-rt plot`` reads it.
3. **Floods of the control socket during a move**: hundreds of connections, clients that
   never read their replies, oversized and invalid UTF-8 lines. The servo thread's own
   counters (late cycles, stale feedback, skipped deadlines; from the recording, per window)
   during the flood are compared with a window before and one after it in the same run; the
   move's reference is exactly the planned one and it ends at its target.
"""
from __future__ import annotations

import json
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from netns import NetNamespace, netns_available

from servo_rt.canopen import frames as F

from .daemon_helpers import (
    CHANNEL,
    SERVO_RT,
    Stalled,
    planned_move,
    retry_stalls,
    rig,
    state_code,
)

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

PERIOD = 0.0005
NODE = 1
OD_RPDO_TIMEOUT = 0x2011      # SYNC cycles without an RPDO before the drive faults
OD_SYNC_TIMEOUT = 0x2010      # us without a SYNC before the drive faults


# ------------------------------------------------------------------------------ bus helpers
class Bus:
    """python-can udp_multicast in the namespace, for the test's own frames."""

    def __init__(self, ns: Any) -> None:
        import can

        with ns.inside():
            self.bus = can.Bus(interface="udp_multicast", channel=CHANNEL)

    def send(self, cob: int, data: bytes) -> None:
        import can

        self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def drain(self) -> list[Any]:
        """The frames queued so far (the socket's buffer holds the 2 kHz traffic since the
        bus was opened; a full buffer drops the newest, such as the reply awaited)."""
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            out.append(m)
        return out

    def wait(self, pred: Any, timeout: float = 2.0) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.bus.recv(max(0.0, end - time.monotonic()))
            if m is not None and pred(m):
                return m
        return None

    def sdo_read(self, index: int, sub: int = 0) -> int:
        """Expedited SDO upload from the drive."""
        self.drain()
        self.send(F.COB_SDO_RX + NODE, F.sdo_initiate_upload(index, sub))
        m = self.wait(lambda m: m.arbitration_id == F.COB_SDO_TX + NODE
                      and struct.unpack_from("<H", m.data, 1)[0] == index)
        assert m is not None, f"no SDO reply for 0x{index:04X}"
        self.drain()
        cmd = m.data[0]
        assert cmd & 0xE3 == 0x43, f"not an expedited upload reply: {bytes(m.data).hex()}"
        size = 4 - ((cmd >> 2) & 3)
        return int.from_bytes(bytes(m.data[4:4 + size]), "little")

    def close(self) -> None:
        self.bus.shutdown()


def _emcy_code(m: Any) -> int | None:
    if m.arbitration_id == F.COB_EMCY + NODE and len(m.data) == 8:
        return int(struct.unpack_from("<H", m.data)[0])
    return None


def _moving(r: Any, q: float, T: float, at: float) -> dict[str, Any]:
    """Enable, move to q (rad, motor side) in T s; wait until `at` s of the move. The move
    starts once the journal holds a chunk (a kill before the first one leaves a recording
    with no rows, nothing to check: a CI run's ctl was quick enough for that)."""
    from servo_rt.daemon.recorder import CHUNK_S

    r.ctl("enable")
    r.wait_status(lambda s: s["t"] >= 2 * CHUNK_S + 0.5, 60.0, "the journal's first chunk")
    reply = json.loads(r.ctl("move", f"{q!r}:{T!r}").stdout)
    st = r.wait_status(lambda s: s["t"] >= reply["t_start"] + at, 60.0, "mid-move")
    if st["state"] != "MOVING":
        raise AssertionError(f"not moving: {st}")
    return {"reply": reply, "status": st}


def _check_journal(r: Any, k_seen: int) -> dict[str, np.ndarray]:
    """The journal of the killed daemon: readable, ticks without gaps, at most the last
    chunk (CHUNK_S) lost, and servo-rt plot reads it."""
    from servo_rt.daemon.recorder import CHUNK_S, journal_path, load

    part = journal_path(r.record)
    assert part.exists() and not r.record.exists(), "the killed daemon wrote no journal"
    rec = load(r.record)
    k = rec["k"]
    assert np.array_equal(k, np.arange(len(k)))
    assert len(k) >= k_seen - (CHUNK_S + 0.5) / PERIOD, (len(k), k_seen)
    png = r.tmp / "killed.png"
    p = subprocess.run([SERVO_RT, "plot", str(r.record), "--out", str(png)],
                       capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0 and png.exists(), p.stdout + p.stderr
    return rec


# ------------------------------------------------------------------------------ 1 + 2: SIGKILL
@pytest.mark.parametrize("sync_after", [True, False], ids=["sync-goes-on", "bus-silent"])
def test_daemon_sigkill_mid_move_drive_watchdog_removes_torque(tmp_path: Path,
                                                               sync_after: bool) -> None:
    # sync-goes-on: the SYNC watchdog (wall time) far out of the way, so that the RPDO
    # watchdog (SYNC cycles) is what acts; bus-silent: the example's (0: 20 periods)
    over = {"axes": {"heartbeat_timeout_s": 1.0, "sync_timeout_s": 30.0 if sync_after else 0.0}}

    def scenario(attempt: int) -> dict[str, Any]:
        with NetNamespace() as ns, rig(ns, tmp_path, over, name=f"try{attempt}") as r:
            bus = Bus(ns)
            try:
                _moving(r, 150.0, 1.5, 0.3)
                # the watchdogs the daemon configured, read back from the drive (it answers
                # SDO while operational; the daemon sends none then)
                res: dict[str, Any] = {"limit": bus.sdo_read(OD_RPDO_TIMEOUT),
                                       "sync_timeout_us": bus.sdo_read(OD_SYNC_TIMEOUT)}
                st = r.status()
                if st["state"] != "MOVING":
                    raise AssertionError(f"not moving before the kill: {st}")
                res["k_seen"] = int(st["loop"]["ticks"])
                bus.drain()
                t_kill = time.monotonic()
                assert r.signal_daemon(signal.SIGKILL) == -signal.SIGKILL
                time.sleep(0.002)
                if sync_after:
                    bus.drain()
                    res["ours"], res["emcy"] = _produce_syncs(bus, res["limit"])
                else:
                    def sync_loss(msg: Any) -> bool:
                        return _emcy_code(msg) == F.EMCY_SYNC_LOSS

                    em = any(sync_loss(x) for x in bus.drain()) or \
                        bus.wait(sync_loss, 10.0) is not None
                    res["emcy_after_s"] = time.monotonic() - t_kill if em else None
                    bus.send(F.COB_SYNC, b"")               # one more row for the log
                    bus.wait(lambda msg: msg.arbitration_id == F.COB_TPDO[0] + NODE, 2.0)
                    res["ours"] = 1
            finally:
                bus.close()
            time.sleep(0.2)
            assert r.stop_plant() == 0, r.plant_output()
            res["rec"] = _check_journal(r, res["k_seen"])
            res["drive"] = r.drive_rows()
            if "FAULT" in r.daemon_output():
                raise Stalled(f"the daemon faulted before the kill: {r.daemon_output()[-500:]}")
            return res

    res, notes = retry_stalls(scenario)
    drv = res["drive"]
    n = len(drv["k"])
    last_daemon = n - res["ours"] - 1          # log row of the daemon's last SYNC
    tau = drv["torque_cmd"]
    assert drv["state"][last_daemon] == "OPERATION_ENABLED" and tau[last_daemon] != 0.0
    zero = np.flatnonzero(tau[last_daemon:] == 0.0)
    assert len(zero), "the torque never went to zero"
    k_zero = last_daemon + int(zero[0])
    assert np.all(tau[k_zero:] == 0.0) and drv["state"][-1] == "FAULT"
    print(f"\n{'; '.join(notes) or 'no retries'}")
    if sync_after:
        syncs = k_zero - last_daemon
        print(f"drive RPDO watchdog 0x2011 = {res['limit']} SYNCs: torque zero at the "
              f"{syncs}th SYNC after the daemon's last (EMCY 0x{res['emcy']:04X}); recording "
              f"{len(res['rec']['k'])} ticks of {res['k_seen']}+ run")
        assert res["limit"] > 0
        assert syncs in (res["limit"] + 1, res["limit"] + 2), (syncs, res["limit"])
        assert res["emcy"] == F.EMCY_RPDO_TIMEOUT
    else:
        print(f"drive SYNC watchdog 0x2010 = {res['sync_timeout_us']} us: EMCY 0x8700 "
              f"{res['emcy_after_s']} s (wall) after the kill; torque zero in the log row "
              f"after it; recording {len(res['rec']['k'])} ticks")
        assert res["emcy_after_s"] is not None, "no EMCY 0x8700 (SYNC loss) from the drive"
        assert k_zero == n - 1                 # the row of the SYNC sent after the EMCY


def _produce_syncs(bus: Bus, limit: int) -> tuple[int, int]:
    """SYNCs in lockstep (each one waits for the drive's answer) until the drive's EMCY;
    then three more for the log. Returns (SYNCs sent, the EMCY code)."""
    sent, code = 0, None
    while code is None and sent < limit + 50:
        bus.send(F.COB_SYNC, b"")
        sent += 1
        m = bus.wait(lambda msg: msg.arbitration_id == F.COB_TPDO[0] + NODE
                     or _emcy_code(msg) not in (None, 0), 2.0)
        assert m is not None, f"the drive did not answer SYNC {sent}"
        code = _emcy_code(m)
        if code is None:      # the TPDO came first: the EMCY may follow it
            m2 = bus.wait(lambda msg: _emcy_code(msg) not in (None, 0), 0.02)
            code = _emcy_code(m2) if m2 is not None else None
    assert code is not None, f"no EMCY within {sent} SYNCs without an RPDO"
    for _ in range(3):
        bus.send(F.COB_SYNC, b"")
        sent += 1
        bus.wait(lambda msg: msg.arbitration_id == F.COB_TPDO[0] + NODE, 2.0)
    return sent, code


# ------------------------------------------------------------------------------ 3: floods
FLOOD_CONNS = 300              # connections opened in a burst (max_clients is 16)
SLOW_CLIENTS = 10              # pipeline status requests, never read
WINDOW_S = 2.0                 # s of control time per window (before, flood, after)


def _flood(path: Path, stop: threading.Event, counts: dict[str, int],
           max_line: int) -> None:
    """One flooding thread: bursts of connections, slow clients, oversized and invalid
    UTF-8 lines, until ``stop``."""
    slow: list[socket.socket] = []
    while not stop.is_set():
        burst = []
        for _ in range(FLOOD_CONNS):
            if stop.is_set():
                break
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(5.0)
            try:
                s.connect(str(path))
                s.sendall(b'{"cmd": "ping"}\n')
            except OSError:
                counts["connect_errors"] += 1
                s.close()
                continue
            burst.append(s)
        for s in burst:
            try:
                line = s.makefile("rb").readline()
                code = json.loads(line)["error"]["code"] if b'"ok":false' in line else "ok"
                counts[code] = counts.get(code, 0) + 1
            except (OSError, ValueError):
                counts["no_reply"] += 1
            s.close()
        while len(slow) < SLOW_CLIENTS and not stop.is_set():
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(5.0)
            try:
                s.connect(str(path))
            except OSError:
                counts["connect_errors"] += 1
                s.close()
                break
            s.setblocking(False)
            slow.append(s)
        for s in slow:
            try:
                s.send(b'{"cmd": "status"}\n' * 200)
            except OSError:
                pass
        for line in (b"x" * (max_line * 3) + b"\n", b'{"cmd": "\xc3\x28"}\n' * 50,
                     b"\xff" * 1000 + b"\n"):
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(5.0)
                try:
                    s.connect(str(path))
                    s.sendall(line)
                    s.recv(4096)
                    counts["bad_lines"] += 1
                except OSError:
                    counts["bad_line_errors"] += 1
    for s in slow:
        s.close()


def _status(r: Any, timeout: float = 60.0) -> dict[str, Any]:
    """status, asked again while the flood holds every client slot (a 'busy' reply)."""
    end = time.monotonic() + timeout
    while True:
        try:
            rep = r.request({"cmd": "status"})
        except OSError:
            rep = {"ok": False, "error": {"code": "connect"}}
        if rep.get("ok"):
            return dict(rep["result"])
        if rep["error"]["code"] not in ("busy", "connect") or time.monotonic() > end:
            raise AssertionError(f"status: {rep}")
        time.sleep(0.005)


def _at(r: Any, t: float) -> dict[str, Any]:
    """Wait until the daemon's control time reaches t (s); FAULT on the way is an error."""
    end = time.monotonic() + 120.0
    while True:
        st = _status(r)
        if st["state"] == "FAULT":
            from servo_rt.daemon.state import timing_fault

            why = timing_fault(st)
            if why:
                raise Stalled(why)
            raise AssertionError(f"FAULT: {st['fault']}")
        if st["t"] >= t:
            return st
        assert time.monotonic() < end, f"control time {t:g} s not reached"
        time.sleep(0.02)


def _window(rec: dict[str, np.ndarray], k0: int, k1: int) -> dict[str, int]:
    """The servo thread's own per-tick counters over ticks [k0, k1): late cycles (woken more
    than a period after their deadline), ticks on stale feedback, deadlines skipped."""
    sel = (rec["k"] >= k0) & (rec["k"] < k1)
    k = rec["k"][sel]
    return {"ticks": int(sel.sum()),
            "late": int(np.count_nonzero(rec["latency_us"][sel] > PERIOD * 1e6)),
            "stale": int(np.count_nonzero(rec["fresh"][sel] == 0)),
            "skipped": int((k[-1] - k[0] + 1) - len(k)) if len(k) else 0}


def test_control_socket_floods_leave_the_servo_thread_and_the_move_alone(
        tmp_path: Path) -> None:
    q_t, T = 150.0, 4 * WINDOW_S + 2.0
    over = {"axes": {"heartbeat_timeout_s": 1.0, "sync_timeout_s": 1.0}}

    def scenario(attempt: int) -> dict[str, Any]:
        with NetNamespace() as ns, rig(ns, tmp_path, over, name=f"try{attempt}") as r:
            r.ctl("enable")
            reply = json.loads(r.ctl("move", f"{q_t!r}:{T!r}").stdout)
            t0 = reply["t_start"] + 0.5
            marks = []
            counts: dict[str, int] = {"connect_errors": 0, "no_reply": 0, "bad_lines": 0,
                                      "bad_line_errors": 0}
            stop = threading.Event()
            flooders = [threading.Thread(target=_flood, args=(r.socket, stop, counts, 65536))
                        for _ in range(2)]
            try:
                for i in range(4):
                    st = _at(r, t0 + i * WINDOW_S)
                    marks.append(int(st["loop"]["ticks"]))
                    if i == 1:
                        for th in flooders:
                            th.start()
                    if i == 2:
                        stop.set()
                        for th in flooders:
                            th.join(60)
                        st = _status(r)                   # the flood's real end
                        marks[-1] = int(st["loop"]["ticks"])
                        _at(r, st["t"] + WINDOW_S + 0.05)   # the window after it
                        break
            finally:
                stop.set()
            final = r.wait_state(("ENABLED",), 120.0)
            assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
            return {"reply": reply, "marks": marks, "counts": counts, "final": final,
                    "rec": r.recording(), "out": r.daemon_output()}

    res, notes = retry_stalls(scenario)
    rec, m, counts = res["rec"], res["marks"], res["counts"]
    before, flood = _window(rec, m[0], m[1]), _window(rec, m[1], m[2])
    after = _window(rec, m[2], m[2] + (m[1] - m[0]))
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"flood replies: {counts}")
    for name, w in (("before", before), ("flood", flood), ("after", after)):
        print(f"  {name:>6}: {w}")
    # beyond max_clients: 'busy' from the server; beyond the listen backlog: EAGAIN
    assert counts.get("busy", 0) > 0 and \
        counts.get("busy", 0) + counts["connect_errors"] > FLOOD_CONNS, counts
    assert counts.get("ok", 0) > 0 and counts["bad_lines"] > 0
    # no worse than without the flood, per tick: the VM's own stalls (one of ~10 ms costs
    # ~20 late ticks in catch-up) hit any window, so 'worse' is beyond twice the worse
    # baseline's rate plus two such stalls
    assert after["ticks"] >= before["ticks"] * 0.9, "the recording ended before the window"
    for key in ("late", "stale", "skipped"):
        rate = max(before[key] / before["ticks"], after[key] / after["ticks"])
        assert flood[key] <= 2 * rate * flood["ticks"] + 40, (key, before, flood, after)
    # the move: the planned reference tick by tick, no fault, at its target
    reply = res["reply"]
    table = planned_move(reply["t_start"], 0.0, [(q_t, T)])
    st = rec["state"]
    win = np.flatnonzero((st == state_code("MOVING")) | (st == state_code("ENABLED")))
    t = rec["t"][win]
    ref = table.evaluate(np.clip(t, table.t_start, table.t_end), order=1)[:, 0]
    assert np.abs(ref - rec["q_ref"][win]).max() < 1e-9
    assert not np.any(st == state_code("FAULT"))
    assert res["final"]["fault"] is None
    assert abs(res["final"]["axes"]["joint1"]["reference"] - q_t) < 1e-9
    assert "Traceback" not in res["out"]
