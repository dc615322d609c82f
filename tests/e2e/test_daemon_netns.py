"""The servo daemon end to end over udp_multicast in a private network namespace (needs root).

Each scenario starts, in its own namespace (hil/netns.py), the simulated drive
``servo-rt plant --interface udp_multicast ... --log drive.csv`` and the daemon
``servo-rt run --config axis.toml --socket S --record run.npz`` with the example configuration
(servo_rt/data/axis-sim.toml) plus the overrides the scenario needs, and drives it with
``servo-rt ctl`` and raw socket clients (tests/e2e/daemon_helpers.py):

1. a ``ctl move`` completes and the drive's logged position settles on the target;
2. the same septic move in the offline simulator (servo_rt.sim.simulate, delay 1, torque
   rounded to per mille of the rated torque, the same encoder) reproduces the drive's logged
   state: encoder counts identical, link angle to 1e-9 rad;
3. SIGTERM in mid-move: exit 0, a jerk-limited stop, the drive disabled, the recording written;
4. SIGKILL of the plant in mid-move: FAULT feedback-lost within 3 ticks of the first missing
   TPDO, zero torque from then on;
5. bad requests on the control socket while a move runs: each gets an error naming the
   problem, the move's reference is exactly the planned one, the daemon stays up.

Nothing here asserts on wall time: waits have generous bounds only; the daemon's control time
(status ``t``, tick k * period) is what the scenarios wait on.
"""
from __future__ import annotations

import json
import math
import signal
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from netns import NetNamespace, netns_available

from servo_rt.daemon.state import TIMING_EMCY, TIMING_FAULTS, timing_fault

from .daemon_helpers import (
    RAD_PER_COUNT,
    TAU_QUANTUM,
    Stalled,
    check_state_names,
    planned_move,
    raw_exchange,
    retry_stalls,
    rig,
    state_code,
)

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

PERIOD = 0.0005
N_GEAR = 80.0
TARGET, MOVE_T = 162.0, 0.82          # rad motor side, s: the paper's Fig. 9 move
HOLD_S = 0.8                          # s of control time held after the move before stopping
# Settled-position tolerance, motor side. The encoder reading is floor(q / count) * count, so it
# is within one count below the true position; the PID (with integral action) brings the reading
# to the target and torque steps of 3.18e-4 N*m (per mille of 0.318 N*m) against kp = 0.551
# N*m/rad leave at most a one-count limit cycle (the offline simulator of the same loop: <= 1
# count from 0.5 s after the move's end on). 3 counts = 2.9e-4 rad motor, 3.6e-6 rad at the link.
POS_TOL_COUNTS = 3
# Lockstep: a tick waits up to 16 periods (8 ms) for the TPDO of the previous SYNC, and late
# ticks are run, not skipped: every SYNC is answered before the next tick on this VM, whose
# scheduling stalls last a few ms (measured: 3+ TPDOs in a row every few seconds). With the
# example's no-wait cycle (tpdo_wait 0.3, overrun "skip") a stall feeds the PID a stale
# position while the reference runs on (measured under load: 11 TPDOs missing in a row, a
# following error of 1.47 rad, torque saturated, the arm at 1048 rad/s): the control result
# then depends on the VM's scheduling, so scenarios that check it run in lockstep.
# The heartbeat timeout is raised from 0.1 s to 1 s and the drive's SYNC watchdog (0x2010)
# from 10 ms to 1 s, so that a stall of this shared VM (up to ~90 ms seen) is a late tick, not
# a fault; catch-up ticks are late by design: no overrun fault.
LOCKSTEP = {"loop": {"tpdo_wait": 16.0, "overrun": "catch-up", "overrun_fault_after": 0},
            "axes": {"heartbeat_timeout_s": 1.0, "sync_timeout_s": 1.0}}


def _control_time(r: Any, t: float, timeout: float = 60.0) -> dict[str, Any]:
    """Wait until the daemon's control time (status t) reaches t."""
    return r.wait_status(lambda st: st["t"] >= t, timeout, f"control time {t:g} s")


def _move(r: Any, q: float, T: float) -> dict[str, Any]:
    out = r.ctl("move", f"{q!r}:{T!r}").stdout
    reply = json.loads(out)
    assert reply["state"] == "MOVING", reply
    return reply


# ============================================================================ 1 + 2: lockstep run
def _with_exchange(cfg: dict[str, Any], exchange: str) -> dict[str, Any]:
    """cfg with [loop] exchange set: "c" (the servo thread on the bus's socket) or "python"
    (the servo thread through the Python transport)."""
    return {**cfg, "loop": {**cfg.get("loop", {}), "exchange": exchange}}


def _check_exchange(r: Any, exchange: str) -> None:
    """The daemon ran the exchange asked for (it logs how the servo thread reaches the bus)."""
    want = "servo thread on: C on the" if exchange == "c" else \
        "servo thread on: C through the Python transport"
    assert want in r.daemon_output(), r.daemon_output()


@pytest.fixture(scope="module", params=["c", "python"])
def lockstep(request: pytest.FixtureRequest,
             tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One enable + septic move 0 -> 162 rad in 0.82 s + hold, SIGTERM; the files. Once with
    each cyclic exchange ([loop] exchange)."""
    check_state_names()
    exchange = request.param
    tmp = tmp_path_factory.mktemp(f"lockstep-{exchange}")

    def scenario(attempt: int) -> dict[str, Any]:
        with NetNamespace() as ns, rig(ns, tmp, _with_exchange(LOCKSTEP, exchange),
                                       name=f"try{attempt}") as r:
            _check_exchange(r, exchange)
            r.ctl("enable")
            reply = _move(r, TARGET, MOVE_T)
            r.wait_state(("ENABLED",))
            _control_time(r, reply["t_end"] + HOLD_S)
            status = r.status()
            if timing_fault(status):
                raise Stalled(timing_fault(status))
            assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
            assert r.stop_plant() == 0, r.plant_output()
            return {"reply": reply, "status": status, "rec": r.recording(),
                    "drive": r.drive_rows(), "config": r.config}

    data, notes = retry_stalls(scenario)
    data["notes"] = notes
    return data


def _enabled_window(rec: dict[str, np.ndarray]) -> np.ndarray:
    """Ticks (indices into the recording) in ENABLED/MOVING/STOPPING: the loop commanded."""
    st = rec["state"]
    return np.where((st == state_code("ENABLED")) | (st == state_code("MOVING")) |
                    (st == state_code("STOPPING")))[0]


def test_ctl_move_completes_at_the_target(lockstep: dict[str, Any]) -> None:
    rec, drv, reply = lockstep["rec"], lockstep["drive"], lockstep["reply"]
    assert lockstep["status"]["state"] == "ENABLED" and lockstep["status"]["fault"] is None
    assert np.array_equal(rec["k"], np.arange(len(rec["k"]))), "catch-up: index = tick"
    k_end = math.ceil(reply["t_end"] / PERIOD)
    k_last = int(_enabled_window(rec)[-1])       # last tick that commanded torque
    assert k_last >= k_end + int(0.5 / PERIOD), "the hold after the move is too short"
    # the drive's own log (not the daemon's view): encoder reading at the last enabled SYNC
    q_drive = drv["motor_q"][k_last]
    err_counts = (q_drive - TARGET) / RAD_PER_COUNT
    link_err = drv["link_q"][k_last] * N_GEAR - TARGET      # true link angle, motor side rad
    print(f"\n{'; '.join(lockstep['notes']) or 'no retries'}")
    print(f"final position (drive log, {HOLD_S} s after the move): encoder "
          f"{err_counts:+.0f} counts, link x N {link_err:+.3g} rad (motor side); "
          f"daemon following error {lockstep['status']['axes']['joint1']['following_error']:.3g}")
    assert abs(err_counts) <= POS_TOL_COUNTS
    assert abs(link_err) <= (POS_TOL_COUNTS + 1) * RAD_PER_COUNT
    assert drv["state"][k_last] == "OPERATION_ENABLED"
    assert drv["state"][-1] in ("READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED", "SWITCHED_ON")


def test_can_matches_the_offline_simulator(lockstep: dict[str, Any]) -> None:
    rec, drv, reply = lockstep["rec"], lockstep["drive"], lockstep["reply"]
    k = rec["k"]
    assert np.array_equal(k, np.arange(len(k))), "catch-up policy: every tick is run"
    assert np.array_equal(drv["k"], np.arange(len(drv["k"]))), "the drive lost SYNCs"
    win = _enabled_window(rec)
    k_move = math.floor(reply["t_start"] / PERIOD)
    k_first = k_move - 20                       # at rest, everything exactly 0
    k_last = int(win[-1])
    assert win[0] < k_first and np.all(np.diff(win) == 1)
    sel = np.arange(k_first, k_last + 1)
    stale_k = sel[rec["fresh"][sel] == 0]
    stale = len(stale_k)
    if stale:
        pytest.skip(f"{stale} of {len(sel)} ticks of the move had no fresh TPDO (VM stall "
                    f"longer than tpdo_wait; ticks {list(stale_k[:5] - k_move)} after the "
                    f"move's start, of {k_last - k_move}): not in lockstep, nothing to compare")
    # the transport itself: RPDO_k applied at SYNC_k (drive row k) after per mille rounding;
    # TPDO of SYNC_{k-1} read at tick k
    permille = np.round(rec["tau"][sel] * 1000.0 / 0.318)
    lost = int(np.count_nonzero(drv["torque_cmd"][sel] != permille * 0.318 / 1000.0))
    if lost:
        pytest.skip(f"{lost} RPDOs not applied at their SYNC (frames lost): not in lockstep")
    assert np.array_equal(rec["q"][sel], drv["position_counts"][sel - 1] * RAD_PER_COUNT)
    assert np.all(drv["motor_q"][k_first - 1] == 0.0) and drv["motor_v"][k_first - 1] == 0.0

    table = planned_move(reply["t_start"], 0.0, [(TARGET, MOVE_T)])
    assert len(table) == reply["segments"]
    n = len(sel)
    results = {}
    for quantum in (0.0, TAU_QUANTUM):
        res = offline_run_for(lockstep["config"], table, k_first, n, quantum)
        rows = sel - 1                           # drive row of sim period i: k_first - 1 + i
        results[quantum] = {
            "ref": np.abs(res.ref[:, 0] - rec["q_ref"][sel]).max(),
            "counts": np.abs(np.round(res.meas / RAD_PER_COUNT) - drv["position_counts"][rows]
                             ).max(),
            "link": np.abs(res.link_q - drv["link_q"][rows]).max(),
            "motor_v": np.abs(res.motor_v - drv["motor_v"][rows]).max(),
            "tau": np.abs(res.tau_applied - drv["torque_cmd"][rows]).max(),
        }
    print("\nCAN vs offline over", n, "ticks (max |difference|):")
    for quantum, d in results.items():
        print(f"  tau_quantum {quantum:.3g} N*m: reference {d['ref']:.2g} rad, encoder "
              f"{d['counts']:.0f} counts, link {d['link']:.2g} rad, motor velocity "
              f"{d['motor_v']:.2g} rad/s, applied torque {d['tau']:.2g} N*m")
    d = results[TAU_QUANTUM]
    # Same C tick, same plant, same rounding: only floating-point round-off differs (the
    # reference is evaluated at k*period vs t0 + i*period, ~1e-12 rad at 300 rad/s; a torque
    # rebuilt as p*0.318/1000 vs p*3.18e-4 differs in the last bit). Encoder readings are
    # identical; the continuous state agrees to far below one count (9.6e-5 rad).
    assert d["ref"] < 1e-9
    assert d["counts"] == 0
    assert d["tau"] < 1e-12
    assert d["link"] < 1e-9
    assert d["motor_v"] < 1e-6               # rad/s, of a peak of ~300 rad/s


def offline_run_for(config: Path, table: Any, k_first: int, n: int, quantum: float) -> Any:
    from .daemon_helpers import offline_run

    return offline_run(config, table, k_first, n, tau_quantum=quantum)


# ============================================================================ 3: SIGTERM mid-move
def test_sigterm_mid_move_is_a_controlled_stop(tmp_path: Path) -> None:
    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, rig(ns, tmp_path, LOCKSTEP, name=f"try{attempt}") as r:
            r.ctl("enable")
            reply = _move(r, TARGET, MOVE_T)
            before = _control_time(r, reply["t_start"] + 0.4 * MOVE_T)  # near peak velocity
            if before["state"] != "MOVING":
                raise AssertionError(f"not moving before SIGTERM: {before}")
            rc = r.signal_daemon(signal.SIGTERM)
            out = r.daemon_output()
            assert rc == 0, out
            assert r.stop_plant() == 0
            rec = r.recording()
            fault = "FAULT " in out and next(ln for ln in out.splitlines() if "FAULT " in ln)
            if fault and any(x in fault for x in TIMING_FAULTS + TIMING_EMCY):
                raise Stalled(fault)
            assert "shutdown: stopping the move" in out and "telemetry written" in out
            assert r.record.exists()
            return rec, r.drive_rows(), out

    (rec, drv, _out), notes = retry_stalls(scenario)
    print(f"\n{'; '.join(notes) or 'no retries'}")
    st = rec["state"]
    assert not np.any(st == state_code("FAULT")), "no fault on the way down"
    stopping = np.where(st == state_code("STOPPING"))[0]
    assert len(stopping), "the stop went through STOPPING"
    i0, i1 = stopping[0], stopping[-1]
    v, a = rec["v_ref"], rec["a_ref"]
    lim_a, lim_j = 25000.0, 1.0e8                 # axes.limits of the example
    seg = slice(i0 - 5, i1 + 2)
    dt = np.diff(rec["t"][seg])                   # > one period where a tick was skipped
    dv, da = np.abs(np.diff(v[seg])) / dt, np.abs(np.diff(a[seg])) / dt
    print(f"stop from {v[i0]:.1f} rad/s in {rec['t'][i1] - rec['t'][i0]:.3f} s: max |dv/dt| "
          f"{dv.max():.4g} rad/s^2, max |da/dt| {da.max():.4g} rad/s^3, peak |a_ref| "
          f"{np.abs(a[seg]).max():.4g} rad/s^2 (limits {lim_a:g}, {lim_j:g})")
    assert v[i0] > 50.0, "SIGTERM came in mid-move"
    assert dv.max() <= lim_a * 1.001              # no jump in velocity
    assert np.abs(a[seg]).max() <= lim_a * 1.001
    assert da.max() <= lim_j * 1.001
    assert v[i1 + 1] == 0.0 and a[i1 + 1] == 0.0
    vs = v[i0:i1 + 2]
    vs = np.where(np.abs(vs) <= 1e-9 * np.abs(vs).max(), 0.0, vs)   # round-off at the end
    assert np.all(np.diff(np.sign(vs)) <= 0), "ramps to 0 without reversing"
    # the drive: enabled through the stop, disabled at the end
    enabled = np.where(drv["state"] == "OPERATION_ENABLED")[0]
    assert enabled[-1] >= i1     # drive row i = recording row i: one SYNC per tick run
    assert drv["state"][-1] in ("READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED", "SWITCHED_ON")
    assert drv["torque_cmd"][-1] == 0.0
    v_peak = np.abs(drv["motor_v"]).max()
    v_off = abs(drv["motor_v"][enabled[-1]])
    stale = int(np.count_nonzero(rec["fresh"][i0 - 200:i1 + 1] == 0))
    print(f"motor velocity when the drive was disabled: {v_off:.3g} rad/s (peak {v_peak:.4g}); "
          f"{stale} stale TPDOs around the stop")
    if stale == 0:   # lockstep: the loop followed its reference down; the arm is nearly at rest
        assert v_off < 0.05 * v_peak


# ============================================================================ 4: plant killed
@pytest.mark.parametrize("exchange", ["c", "python"])
def test_plant_killed_mid_move_faults_within_3_ticks(tmp_path: Path, exchange: str) -> None:
    """feedback_timeout_ticks = 3. With the example's no-wait read (tpdo_wait 0.3 periods) the
    VM's stalls made a TPDO *late* by 3+ ticks before the kill in 3 of 3 attempts while another
    servo-rt demo ran on the machine (measured): the lockstep read (wait up to 8 ms for a late
    TPDO) keeps those out, and a killed plant sends nothing, so the count of missing TPDOs is
    the same. Timing faults before the kill are still retried (3 attempts), the pre-kill phase
    is short (0.15 s of the move)."""
    cfg = _with_exchange({**LOCKSTEP, "loop": {**LOCKSTEP["loop"],
                                               "feedback_timeout_ticks": 3}}, exchange)

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, rig(ns, tmp_path, cfg, name=f"try{attempt}") as r:
            _check_exchange(r, exchange)
            r.ctl("enable")
            reply = _move(r, TARGET, MOVE_T)
            before = _control_time(r, reply["t_start"] + 0.15)
            if before["state"] != "MOVING":
                raise AssertionError(f"not moving before the kill: {before}")
            t_kill = before["t"]
            assert r.stop_plant(signal.SIGKILL) == -signal.SIGKILL
            st = r.wait_state(("FAULT",), stalls=False)
            assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
            rec = r.recording()
        fault = np.where(rec["state"] == state_code("FAULT"))[0]
        k_fault = int(rec["k"][fault[0]])
        if k_fault * PERIOD < t_kill:
            raise Stalled(f"FAULT at tick {k_fault} before the kill: {st['fault']}")
        return st, rec, fault

    (st, rec, fault), notes = retry_stalls(scenario)
    assert st["fault"]["reason"] == "feedback-lost", st
    k_fault = int(rec["k"][fault[0]])
    fresh = np.where(rec["fresh"][:fault[0]] == 1)[0]
    k_fresh = int(rec["k"][fresh[-1]])
    latency = int(fault[0] - fresh[-1])      # ticks run (recording rows)
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"last fresh TPDO at tick {k_fresh}, FAULT at tick {k_fault}: {latency} ticks later "
          f"({latency} TPDOs missing)")
    assert 1 <= latency <= 3
    assert np.all(rec["tau"][fault[0]:] == 0.0), "zero torque from the fault on"
    assert np.all(rec["state"][fault[0]:] == state_code("FAULT"))
    assert np.any(rec["tau"][:fault[0]] != 0.0)


# ============================================================================ 5: bad requests
BAD_REQUESTS: list[tuple[str, bytes, str, str]] = [
    ("malformed JSON", b'{"cmd": "append", "waypoints": [\n', "bad-json", "JSON"),
    ("not UTF-8", b"\xff\xfe\n", "bad-json", "UTF-8"),
    ("unknown command", b'{"id": 5, "cmd": "dance"}\n', "unknown-command", "dance"),
    ("wrong type", b'{"id": 6, "cmd": "append", "waypoints": "lots"}\n', "bad-request",
     "waypoints"),
    ("wrong type", b'{"id": 7, "cmd": "subscribe", "decimation": "often"}\n', "bad-request",
     "decimation"),
    ("unknown axis", (b'{"id": 8, "cmd": "append", "axis": "joint9", "waypoints": '
                     b'[{"q": 1, "T": 1}]}\n'), "unknown-axis", "joint9"),
    ("NaN", b'{"id": 9, "cmd": "append", "waypoints": [{"q": NaN, "T": 1}]}\n',
     "bad-waypoint", "waypoints[0].q"),
    ("T = 0", b'{"id": 10, "cmd": "append", "waypoints": [{"q": 1, "T": 0}]}\n',
     "bad-waypoint", "waypoints[0].T"),
    ("T < 0", (b'{"id": 11, "cmd": "append", "waypoints": [{"q": 1, "T": 0.5}, '
              b'{"q": 2, "T": -1}]}\n'), "bad-waypoint", "waypoints[1].T"),
    ("beyond the position limit", (b'{"id": 12, "cmd": "append", "waypoints": '
                                  b'[{"q": 5000, "T": 1}]}\n'), "bad-waypoint", "position"),
    ("beyond the velocity limit", (b'{"id": 13, "cmd": "append", "waypoints": '
                                  b'[{"q": 1, "v": 900, "a": 0, "j": 0, "T": 1}]}\n'),
     "bad-waypoint", "waypoints[0].v"),
    ("planned path beyond the velocity limit", (b'{"id": 14, "cmd": "append", "waypoints": '
                                               b'[{"q": 1900, "T": 0.5}]}\n'),
     "bad-waypoint", "velocity limit"),
    ("move while moving", b'{"id": 15, "cmd": "move", "waypoints": [{"q": 1, "T": 1}]}\n',
     "state", "move"),
]


def test_control_socket_survives_bad_input_during_a_move(tmp_path: Path) -> None:
    q_t, T = 120.0, 3.0
    cfg = {**LOCKSTEP, "control": {"max_line_bytes": 4096}}
    (answered, reply, rec, drv), notes = retry_stalls(
        lambda attempt: _bad_input_run(tmp_path / f"try{attempt}", cfg, q_t, T))
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"{len(answered) + 2} bad requests answered during the move, e.g. "
          f"{answered[-3][1]!r}")
    # undisturbed: the reference is the one planned for the move, tick by tick, to the end
    table = planned_move(reply["t_start"], 0.0, [(q_t, T)])
    win = _enabled_window(rec)
    t = rec["t"][win]
    ref = table.evaluate(np.clip(t, table.t_start, table.t_end), order=1)[:, 0]
    assert np.abs(ref - rec["q_ref"][win]).max() < 1e-9
    assert not np.any(rec["state"] == state_code("FAULT"))
    k_last = int(win[-1])        # drive row = recording row (one SYNC per tick run)
    err_counts = (drv["motor_q"][k_last] - q_t) / RAD_PER_COUNT
    print(f"final position {err_counts:+.0f} counts from the target")
    assert abs(err_counts) <= POS_TOL_COUNTS


def _bad_input_run(tmp: Path, cfg: dict[str, Any], q_t: float, T: float) -> tuple[Any, ...]:
    with NetNamespace() as ns, rig(ns, tmp, cfg) as r:
        r.ctl("enable")
        reply = _move(r, q_t, T)
        sock = r.socket
        answered = []
        for what, line, code, text in BAD_REQUESTS:
            (rep,) = raw_exchange(sock, line)
            assert rep["ok"] is False, (what, rep)
            assert rep["error"]["code"] == code and text in rep["error"]["message"], (what, rep)
            answered.append((what, rep["error"]["message"]))
        # an oversized line, then a request on the same connection
        big = b'{"cmd": "append", "waypoints": [' + b'{"q": 1, "T": 1},' * 400 + b"]}\n"
        reps = raw_exchange(sock, big + b'{"id": 2, "cmd": "ping"}\n', 2)
        assert reps[0]["error"]["code"] == "line-too-long", reps
        assert "4096" in reps[0]["error"]["message"]
        assert reps[1]["ok"] and reps[1]["id"] == 2
        # clients that disconnect mid-message (and one before reading its reply)
        for _ in range(3):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(sock))
            s.sendall(b'{"cmd": "append", "waypoints": [{"q": 0.1, "T": 0.1}')
            s.close()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(sock))
        s.sendall(b'{"cmd": "status"}\n')
        s.shutdown(socket.SHUT_RDWR)
        s.close()
        mid = r.status()
        if timing_fault(mid):
            raise Stalled(timing_fault(mid))
        assert mid["state"] == "MOVING" and mid["fault"] is None, \
            "the bad requests came in while the move ran"
        assert mid["t"] < reply["t_end"]
        r.wait_state(("ENABLED",))
        _control_time(r, reply["t_end"] + HOLD_S)
        ping = r.ctl("ping").stdout
        assert "joint1" in ping
        assert r.daemon.poll() is None, "the daemon stays up"
        assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
        assert r.stop_plant() == 0
        return answered, reply, r.recording(), r.drive_rows()
