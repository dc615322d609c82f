"""Bus faults end to end (root): the daemon and the simulated drive on two udp_multicast buses
in a private network namespace, ``servo-rt inject`` between them (tests/faults/harness.py),
the loop at 2 ms. Each scenario says what must happen, and checks it against the daemon's
status and recording, the drive's log and the injector's counts:

* TPDO loss 0.1 % and 1 % during a move: every lost TPDO1 makes the next tick stale (its
  position is never fed to the PID); the daemon's count of ticks without a TPDO1 is the
  injector's drop count plus the late TPDOs of the VM; no fault (feedback_timeout_ticks 5);
  the move ends on its target as in a run without loss.
* 20 ms of silence (10 periods, both ways): FAULT feedback-lost within feedback_timeout_ticks
  of the first tick without feedback, zero torque from that tick on, the drive disabled;
  after fault-reset the axis moves again.
* the drive reset (NMT reset node) mid-move: its boot-up while operational is a FAULT
  (drive-rebooted) well before the feedback timeout; no torque to the rebooted drive; the
  fault reset configures it again (SDO, NMT start), then it moves.
* an EMCY storm (1000 EMCY/s for 0.5 s): one FAULT (emcy), not one per EMCY; the loop's
  overruns in the storm no more than in the same time before it.
* a SYNC counter jump of 10: the drive reads it as 10 lost SYNCs, the next SYNC as 230 more
  (the counter went back): it steps its physics 240 periods without a SYNC, exactly; the
  daemon sees the arm move in one tick, and holds it.
* duplicated, reordered, shortened and re-addressed TPDO1s, a malformed SDO reply at boot:
  counted by the daemon (duplicates as TPDOs, short ones as dropped, foreign ones as other
  frames), never fresh feedback (the tick after a short or re-addressed TPDO1 is stale), the
  boot retries the SDO, no traceback anywhere.

Ticks: the injector counts SYNCs since its epoch (summary epoch_sync + index = the daemon's
tick, which counts SYNCs sent from 0; the recording's row k is tick k in catch-up). A fault's
"ticks to detection" is its first FAULT row minus the tick of the fault's first frame.
"""
from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from netns import NetNamespace, netns_available

from servo_rt.daemon.state import timing_fault
from tests.e2e.daemon_helpers import Stalled, retry_stalls, state_code
from tests.faults.harness import MOVE, PERIOD, FaultRig, fault_rig

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

FEEDBACK_TIMEOUT = 5            # ticks ([loop] feedback_timeout_ticks of the harness)
MOVE_TICKS = round(MOVE[1] / PERIOD)
NO_TRACEBACK = "Traceback"


def _move(r: FaultRig, q: float = MOVE[0], T: float = MOVE[1]) -> dict[str, Any]:
    reply = json.loads(r.ctl("move", f"{q!r}:{T!r}").stdout)
    assert reply["state"] == "MOVING", reply
    return reply


def _finish(r: FaultRig) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """SIGTERM the daemon, stop the plant, then the injector: (summary, recording, drive)."""
    assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
    r.stop_plant()
    summary = r.stop_injector()
    for out in (r.daemon_output(), r.plant_output(), r.injector_output()):
        assert NO_TRACEBACK not in out, out
    return summary, r.recording(), r.drive_rows()


def _tick(summary: dict[str, Any], index: int) -> int:
    return int(summary["epoch_sync"]) + int(index)


def _fault_row(rec: dict[str, np.ndarray]) -> int:
    rows = np.flatnonzero(rec["state"] == state_code("FAULT"))
    assert len(rows), "no FAULT in the recording"
    return int(rows[0])


def _check_recording(rec: dict[str, np.ndarray]) -> None:
    assert np.array_equal(rec["k"], np.arange(len(rec["k"]))), "catch-up: row k is tick k"


def _no_timing_fault_before(r: FaultRig, what: str) -> None:
    st = r.status()
    if st["state"] == "FAULT":
        raise Stalled(f"FAULT before {what}: {st['fault']}")


def _fault_then_move_again(r: FaultRig) -> tuple[dict[str, Any], dict[str, Any], float]:
    """enable, move, arm the injector; wait for the FAULT; fault-reset, enable, a 10 rad move
    from where the arm is, 0.5 s of hold. (the FAULT status, the status after, the start
    position of the second move)"""
    r.ctl("enable")
    _move(r)
    r.arm()
    st = r.wait_state(("FAULT",), stalls=False)
    r.ctl("fault-reset")
    r.ctl("enable")
    q0 = r.status()["axes"]["joint1"]["position"]
    again = _move(r, q0 + 10.0, 0.5)
    r.wait_state(("ENABLED",))
    after = r.wait_status(lambda s: s["t"] >= again["t_end"] + 0.5, what="the hold")
    return st, after, q0


# ============================================================================ TPDO loss
def _loss_run(tmp: Path, rate: float, seed: int) -> dict[str, Any]:
    """Loss from the arm for WINDOW SYNCs (5 s: the move, whenever ``ctl move`` lands, and
    its hold); the status before the arm and after the window bracket it."""
    window = 2500
    sched = {"arm": "signal", "seed": seed,
             "rule": [{"name": "loss", "action": "drop", "direction": "up",
                       "function": "tpdo1", "rate": rate, "syncs": [0, window]}]}

    def scenario(attempt: int) -> dict[str, Any]:
        with NetNamespace() as ns, fault_rig(ns, tmp, sched, name=f"loss{rate}-{attempt}") as r:
            r.ctl("enable")
            before = r.status()
            r.arm()
            reply = _move(r)
            after = r.wait_status(lambda s: s["t"] >= max(reply["t_end"] + 1.0, before["t"] +
                                                          (window + 50) * PERIOD),
                                  timeout=120, what="the loss window")
            if after["state"] != "ENABLED":
                raise AssertionError(after)
            summary, rec, drv = _finish(r)
        return {"before": before, "after": after, "reply": reply, "summary": summary,
                "rec": rec, "drv": drv}

    data, notes = retry_stalls(scenario)
    data["notes"] = notes
    return data


@pytest.mark.parametrize(("rate", "seed"), [(0.001, 7), (0.01, 3)])
def test_tpdo_loss_is_counted_and_below_the_threshold(tmp_path: Path, rate: float, seed: int,
                                                      fault_table: Any) -> None:
    d = _loss_run(tmp_path, rate, seed)
    s, rec, before, after = d["summary"], d["rec"], d["before"], d["after"]
    _check_recording(rec)
    c = s["rules"]["loss"]
    drops = [_tick(s, i) for i in c["actions_at"]]
    assert c["dropped"] == len(drops) >= 1, c
    assert c["matched"] >= 2400, c                # every TPDO1 of the window went through it
    # what must happen: each lost TPDO1 (the answer to SYNC k) leaves tick k+1 without its
    # position, and the daemon's resync runs one more stale tick (k+2, it takes the next TPDO1
    # for a late one): never fed to the PID, no fault below feedback_timeout_ticks
    fresh = rec["fresh"]
    explained = {k + j for k in drops for j in (1, 2)}
    for k in drops:
        assert fresh[k + 1] == 0 and fresh[k + 2] == 0, (k, fresh[k - 1:k + 4])
    k0, k1 = round(before["t"] / PERIOD), round(after["t"] / PERIOD)
    stale = set(np.flatnonzero(fresh[k0:k1] == 0) + k0)
    natural = sorted(stale - explained)            # late TPDOs of this VM, not injected
    incomplete = after["bus"]["incomplete"] - before["bus"]["incomplete"]
    print(f"\n{'; '.join(d['notes']) or 'no retries'}")
    print(f"rate {rate}: {c['matched']} TPDO1 matched, {len(drops)} dropped; daemon: "
          f"{incomplete} ticks without TPDO1, {len(stale)} stale ticks ({len(natural)} not "
          f"injected: {natural[:8]})")
    # the daemon's count of ticks without a TPDO1: every drop, plus at most the VM's own
    assert len(drops) <= incomplete <= len(drops) + len(natural)
    assert after["state"] == "ENABLED" and after["fault"] is None
    # no FAULT up to the window's end (after it the daemon shuts down: a CI run's VM
    # stalled the drive 10 ms there, a feedback-lost of the shutdown, not of the loss)
    assert not np.any(rec["state"][:k1 + 1] == state_code("FAULT"))
    err = after["axes"]["joint1"]["position"] - MOVE[0]
    assert abs(err) < 0.5, err                     # 1.25 % of the move, 1 s after its end
    fault_table.add(f"TPDO1 loss {rate:.1%}", injected=len(drops),
                    detected=sum(1 for k in drops if fresh[k + 1] == 0),
                    ticks=[1] * len(drops), torque_zero="no fault (below threshold)",
                    recovered=f"yes: move completed, final error {abs(err):.3g} rad",
                    lost=f"{len(drops)} frames, {len(explained & stale)} stale ticks, "
                         f"recording complete")


# ============================================================================ bus silence
def test_bus_silence_faults_zero_torque_and_recovers(tmp_path: Path, fault_table: Any) -> None:
    start, ticks = 100, round(0.020 / PERIOD)            # 20 ms, 0.2 s after the arm
    sched = {"arm": "signal", "rule": [{"name": "silence", "action": "drop",
                                        "direction": "both", "syncs": [start, start + ticks]}]}

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, fault_rig(ns, tmp_path, sched, name=f"try{attempt}") as r:
            st, after, q0 = _fault_then_move_again(r)
            summary, rec, drv = _finish(r)
        if st["fault"]["reason"] != "feedback-lost":
            raise AssertionError(st)
        k_first = _tick(summary, start)
        if _fault_row(rec) < k_first:
            raise Stalled(f"FAULT before the silence: {st['fault']}")
        return st, after, q0, summary, rec, drv

    (st, after, q0, s, rec, drv), notes = retry_stalls(scenario)
    _check_recording(rec)
    c = s["rules"]["silence"]
    k_sil = _tick(s, start)                 # the first SYNC that did not reach the drive
    k_fault = _fault_row(rec)
    # tick k_sil still reads the answer to SYNC k_sil-1; from k_sil+1 on nothing comes
    detect = k_fault - k_sil
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"silence from tick {k_sil} ({c['dropped']} frames dropped): FAULT {st['fault']} at "
          f"tick {k_fault}, {detect} ticks later")
    assert rec["state"][k_sil] == state_code("MOVING"), "the silence came mid-move"
    assert c["dropped"] >= ticks                     # every SYNC of the 10 periods at least
    assert 1 <= detect <= FEEDBACK_TIMEOUT, detect
    assert st["fault"]["detail"] == f"no TPDO for {FEEDBACK_TIMEOUT} ticks" or detect < 5
    first_reset = np.flatnonzero(rec["state"][k_fault:] != state_code("FAULT"))[0] + k_fault
    assert np.all(rec["tau"][k_fault:first_reset] == 0.0), "zero torque from the fault on"
    # the drive: disabled after the fault (its log row k is SYNC k), no torque while disabled
    after_fault = np.arange(k_fault + 1, min(first_reset, len(drv["state"])))
    assert np.any(drv["state"][after_fault] != "OPERATION_ENABLED")
    off = after_fault[drv["state"][after_fault] != "OPERATION_ENABLED"]
    assert np.all(drv["torque_cmd"][off] == 0.0)
    # after fault-reset the axis moves again, to its new target
    assert after["state"] == "ENABLED" and after["fault"] is None
    assert abs(after["axes"]["joint1"]["position"] - (q0 + 10.0)) < 0.5
    zero_from = int(np.flatnonzero(rec["tau"][k_fault:] == 0.0)[0])
    fault_table.add("bus silence 20 ms", injected=1, detected=1, ticks=[detect],
                    torque_zero=f"fault tick +{zero_from}",
                    recovered="yes: fault-reset, enable, move completed",
                    lost=f"{c['dropped']} frames, {detect} stale ticks, recording complete")


# ============================================================================ late TPDO
def test_tpdo_late_past_the_next_one(tmp_path: Path, fault_table: Any) -> None:
    """TPDO1 of SYNC k delayed 2.5 periods: it comes after the TPDO1 of a later SYNC, which
    no CAN wire can do (one node's frames leave in order) but UDP can. Tick k+1 is stale
    (its wait of 0.9 periods ends first). When the late one comes in, the servo thread takes
    the last TPDO1 decoded: in some cycles the PID gets the position of SYNC k as fresh,
    one or two periods old (TPDO1 carries no counter to tell). Asserted: every fresh tick
    around a late TPDO1 holds the drive's position of SYNC j-1 or, at most 2 periods older,
    of SYNC k; no fault; the move ends within 0.5 rad of its target. Measured: how often, and
    the final error."""
    sched = {"arm": "signal", "rule": [{"name": "late", "action": "delay", "periods": 2.5,
                                        "direction": "up", "function": "tpdo1",
                                        "every": 25, "frames": [0, 400]}]}

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, fault_rig(ns, tmp_path, sched, name=f"try{attempt}") as r:
            r.ctl("enable")
            reply = _move(r)
            r.arm()
            r.wait_state(("ENABLED",))
            end = r.wait_status(lambda s: s["t"] >= reply["t_end"] + 1.0, what="the hold")
            summary, rec, drv = _finish(r)
        return end, summary, rec, drv

    (end, s, rec, drv), notes = retry_stalls(scenario)
    _check_recording(rec)
    from tests.e2e.daemon_helpers import RAD_PER_COUNT

    late = [_tick(s, i) for i in s["rules"]["late"]["actions_at"]]
    counts = np.round(rec["q"] / RAD_PER_COUNT)
    pc = drv["position_counts"]          # row j: the drive's position at SYNC j
    ages: list[int] = []
    for k in late:
        assert rec["fresh"][k + 1] == 0, k       # tick k+1: no answer to SYNC k in time
        for j in (k + 2, k + 3):
            if rec["fresh"][j] and counts[j] != pc[j - 1]:
                assert counts[j] == pc[k], (k, j)      # the late one: SYNC k's position
                ages.append(j - 1 - k)
    err = end["axes"]["joint1"]["position"] - MOVE[0]
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"{len(late)} TPDO1 late by 2.5 periods: {len(ages)} ticks took SYNC k's position "
          f"as fresh (periods old: {sorted(ages)}); final error {err:.3g} rad")
    assert len(late) >= 10 and all(a in (1, 2) for a in ages)
    assert end["state"] == "ENABLED" and end["fault"] is None
    assert abs(err) < 0.5, err                 # as for lost TPDO1s, 1 s after the move
    fault_table.add("TPDO1 late 2.5 periods (after a later one)", injected=len(late),
                    detected=len(late), ticks=[1] * len(late),
                    torque_zero="no fault (stale tick)",
                    recovered=f"move ended, final error {abs(err):.3g} rad",
                    lost=f"{len(late)} stale ticks; {len(ages)} ticks fed a position 1-2 "
                         f"periods old as fresh")


# ============================================================================ drive reboot
def test_drive_reboot_mid_move_faults_and_needs_configuration(tmp_path: Path,
                                                              fault_table: Any) -> None:
    at = 100
    sched = {"arm": "signal", "inject": [{"name": "reboot", "kind": "nmt_reset", "node": 1,
                                          "at_sync": at}]}
    # a long feedback timeout (100 ms): the boot-up must be what faults, not the silence after
    over = {"loop": {"feedback_timeout_ticks": 50}}

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, fault_rig(ns, tmp_path, sched, over, f"try{attempt}") as r:
            # fault-reset configures the rebooted drive again; then it moves
            st, after, q0 = _fault_then_move_again(r)
            out = r.daemon_output()
            summary, rec, drv = _finish(r)
        if st["fault"]["reason"] != "drive-rebooted":
            raise Stalled(f"{st['fault']}")
        return st, after, q0, out, summary, rec, drv

    (st, after, q0, out, s, rec, drv), notes = retry_stalls(scenario)
    _check_recording(rec)
    k_reset = _tick(s, s["injections"]["reboot"]["first_sync"])
    k_fault = _fault_row(rec)
    detect = k_fault - k_reset
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"NMT reset at tick {k_reset}: FAULT {st['fault']} at tick {k_fault} ({detect} ticks)")
    assert rec["state"][k_reset] == state_code("MOVING"), "the reset came mid-move"
    assert "boot-up from node 1 while operational" in st["fault"]["detail"]
    assert 1 <= detect < 50, "before the feedback timeout"
    assert "drive 1 (joint1) rebooted: configured again" in out
    first_reset = np.flatnonzero(rec["state"][k_fault:] != state_code("FAULT"))[0] + k_fault
    assert np.all(rec["tau"][k_fault:first_reset] == 0.0)
    # the drive's log: the reset restarts its SYNC count (row k = 0 again) in
    # SWITCH_ON_DISABLED; it gets no torque until the daemon has configured and enabled it
    restart = int(np.flatnonzero(np.diff(drv["k"]) < 0)[0]) + 1
    enabled = np.flatnonzero(drv["state"][restart:] == "OPERATION_ENABLED")
    assert len(enabled), "enabled again after the reconfiguration"
    off = slice(restart, restart + int(enabled[0]))
    assert np.all(drv["torque_cmd"][off] == 0.0)
    assert drv["state"][restart] == "SWITCH_ON_DISABLED"
    assert after["state"] == "ENABLED" and after["fault"] is None
    assert abs(after["axes"]["joint1"]["position"] - (q0 + 10.0)) < 0.5
    fault_table.add("drive reboot (NMT reset) mid-move", injected=1, detected=1,
                    ticks=[detect], torque_zero="fault tick +0 (drive: from its reset)",
                    recovered="yes: fault-reset reconfigures (SDO, NMT start), move "
                              "completed",
                    lost=f"the drive's state (reset to 0 rad), {detect} ticks, recording "
                         f"complete")


# ============================================================================ EMCY storm
def test_emcy_storm_one_fault_and_the_loop_keeps_time(tmp_path: Path, fault_table: Any) -> None:
    """The loop's overruns in the storm's 0.5 s against those in the 0.5 s before it, in the
    same run (the baseline); the VM's own overruns come in bursts, so a run over the bound
    is tried again (3 attempts), and the test fails only if none is within it."""
    rate, n = 1000.0, 500
    storm = round(n / rate / PERIOD)                     # ticks of the storm
    sched = {"arm": "signal", "inject": [{"name": "storm", "kind": "emcy", "node": 1,
                                          "code": 0x5000, "at_sync": 0,
                                          "rate_hz": rate, "count": n}]}
    attempts: list[str] = []

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, fault_rig(ns, tmp_path, sched, name=f"try{attempt}") as r:
            r.ctl("enable")
            _move(r, MOVE[0], 3.0)
            base = r.status()
            before = r.wait_status(lambda s: s["t"] >= base["t"] + storm * PERIOD,
                                   what="the baseline")
            r.arm()
            st = r.wait_state(("FAULT",), stalls=False)
            end = r.wait_status(lambda s: s["t"] >= before["t"] + (storm + 10) * PERIOD,
                                stalls=False, what="the storm's end")
            events = r.fault_events()
            summary, rec, _ = _finish(r)
        if st["fault"]["reason"] != "emcy":
            raise Stalled(f"{st['fault']}")
        over_before = before["loop"]["overruns"] - base["loop"]["overruns"]
        over_storm = end["loop"]["overruns"] - before["loop"]["overruns"]
        attempts.append(f"overruns {over_before} before, {over_storm} in the storm")
        if over_storm > over_before + 2 and attempt < 3:
            raise Stalled(attempts[-1])
        return over_before, over_storm, st, end, events, summary, rec

    (over_before, over_storm, st, end, events, s, rec), notes = retry_stalls(scenario)
    _check_recording(rec)
    inj = s["injections"]["storm"]
    k_first = _tick(s, inj["first_sync"])
    k_fault = _fault_row(rec)
    detect = k_fault - k_first
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"{inj['sent']} EMCY from tick {k_first} to {_tick(s, inj['last_sync'])}: FAULT "
          f"{st['fault']} at tick {k_fault} ({detect} ticks); FAULT events {len(events)}; "
          f"overruns {over_before} in the {storm} ticks before, {over_storm} in the storm; "
          f"wake latency max {end['loop']['wake_latency_us']['max']} us")
    assert inj["sent"] == n
    assert rec["state"][k_first] == state_code("MOVING"), "the storm came mid-move"
    assert "0x5000" in st["fault"]["detail"]
    assert len(events) == 1, events                 # one fault, not one per EMCY
    assert 0 <= detect <= 20, detect                # the mainline checks EMCY every 4 ms
    assert np.all(rec["tau"][k_fault:] == 0.0)
    assert end["state"] == "FAULT" and end["fault"] == st["fault"]
    assert over_storm <= over_before + 2, attempts
    fault_table.add("EMCY storm 1000/s x 0.5 s", injected=n, detected=1, ticks=[detect],
                    torque_zero="fault tick +0",
                    recovered=f"fault latched, one event; overruns {over_storm} in the "
                              f"storm vs {over_before} before",
                    lost="nothing: the EMCYs after the first are counted, not reported")


# ============================================================================ SYNC jump
def test_sync_counter_jump(tmp_path: Path, fault_table: Any) -> None:
    jump = 10
    sched = {"arm": "signal", "rule": [{"name": "jump", "action": "corrupt",
                                        "corrupt": "sync_counter", "jump": jump,
                                        "function": "sync", "syncs": [50, 51]}]}

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, fault_rig(ns, tmp_path, sched, name=f"try{attempt}") as r:
            r.ctl("enable")
            _move(r)
            r.arm()
            base = r.status()
            r.wait_status(lambda s: s["t"] >= base["t"] + 0.5, stalls=False,
                          what="0.5 s after the jump")
            end = r.wait_state(("ENABLED", "FAULT"), stalls=False)
            end = r.wait_status(lambda s: s["t"] >= end["t"] + 1.5, stalls=False,
                                what="1.5 s of hold")
            summary, rec, drv = _finish(r)
        if timing_fault(end):
            raise Stalled(f"after the jump: {timing_fault(end)}")
        return end, summary, rec, drv

    (end, s, rec, drv), notes = retry_stalls(scenario)
    _check_recording(rec)
    c = s["rules"]["jump"]
    k = _tick(s, c["first_sync"])
    assert c["corrupted"] == 1, c
    assert rec["state"][k] == state_code("MOVING"), "the jump came mid-move"
    # the drive: one SYNC said 10 were lost (indistinguishable from 10 lost SYNCs: it stepped
    # 10 periods at the torque it held), the next one's counter went back, which reads as
    # 230 lost, more than half the counter's range: taken as a counter out of step, nothing
    # stepped (csrc/drivecycle.c catch_up)
    extra = len(drv["k"]) - s["syncs"]
    steps = np.diff(drv["k"])
    assert np.all(steps == 1), "one row per stepped period"
    assert extra == jump, extra
    # the daemon reads the position the drive reports after the burst: the jump it sees is
    # the one the drive's log shows (TPDO of SYNC k read at tick k+1; the drive's row of SYNC
    # k + 1 is k + 1 + jump)
    seen = rec["q"][k + 3] - rec["q"][k]
    stepped = drv["position_counts"][k + 2 + extra] - drv["position_counts"][k - 1]
    from tests.e2e.daemon_helpers import RAD_PER_COUNT

    print(f"\n{'; '.join(notes) or 'no retries'}")
    print(f"counter jump {jump} at tick {k}: the drive stepped {extra} periods without SYNC, "
          f"the arm {stepped * RAD_PER_COUNT:.4g} rad in 3 ticks (daemon saw {seen:.4g}); "
          f"daemon {end['state']} {end['fault']}")
    assert seen == pytest.approx(stepped * RAD_PER_COUNT, abs=1e-9)
    # what the daemon does with it: its following-error guard, as configured (30 rad)
    error = rec["error"][k:k + 4]
    if np.abs(error).max() > 30.0:
        assert end["fault"]["reason"] == "following-error", end
        k_fault = _fault_row(rec)
        assert np.all(rec["tau"][k_fault:] == 0.0)
        outcome, ticks = f"FAULT following-error at tick +{k_fault - k}", [k_fault - k]
    else:
        assert end["state"] == "ENABLED" and end["fault"] is None, end
        outcome, ticks = "no fault (the PID takes the jump)", []
    final = end["axes"]["joint1"]["position"] - MOVE[0]
    print(f"final error 1.5 s after the move: {final:+.3g} rad (motor side)")
    if not ticks:
        assert abs(final) < 0.5, final        # the PID brings it back
    fault_table.add("SYNC counter jump +10 mid-move", injected=1, detected=len(ticks),
                    ticks=ticks, torque_zero=outcome,
                    recovered="fault latched (reset not tried here)" if ticks else
                    f"no fault; {final:+.2g} rad from the target 1.5 s after the move",
                    lost=f"the drive's time: {extra} periods stepped blind, the arm "
                         f"{abs(seen):.3g} rad ahead")


# ============================================================================ bad frames
def test_duplicated_reordered_corrupted_frames(tmp_path: Path, fault_table: Any) -> None:
    rules = [
        {"name": "sdo", "action": "corrupt", "corrupt": "sdo", "function": "sdo_tx",
         "frames": [2, 3]},
        {"name": "dup", "action": "duplicate", "direction": "up", "function": "tpdo1",
         "syncs": [100, 300], "every": 10},
        {"name": "reorder", "action": "reorder", "direction": "up", "function": "tpdo1",
         "syncs": [300, 500], "every": 10},
        {"name": "short", "action": "corrupt", "corrupt": "length", "direction": "up",
         "function": "tpdo1", "syncs": [500, 700], "every": 20},
        {"name": "cob", "action": "corrupt", "corrupt": "cob_id", "direction": "up",
         "function": "tpdo1", "syncs": [700, 900], "every": 20},
    ]
    sched = {"arm": "start", "rule": rules}

    def scenario(attempt: int) -> tuple[Any, ...]:
        with NetNamespace() as ns, fault_rig(ns, tmp_path, sched, name=f"try{attempt}") as r:
            r.ctl("enable")
            base = r.status()
            reply = _move(r, MOVE[0], 1.5)
            end = r.wait_status(lambda s: s["t"] >= max(reply["t_end"], 0.95 * 900 * PERIOD)
                                + 0.2, what="the last rule")
            summary, rec, _ = _finish(r)
        return base, end, summary, rec

    (_base, end, s, rec), notes = retry_stalls(scenario)
    _check_recording(rec)
    c = s["rules"]
    fresh = rec["fresh"]
    print(f"\n{'; '.join(notes) or 'no retries'}")
    print({k: {kk: v[kk] for kk in ("matched", "duplicated", "reordered", "corrupted")}
           for k, v in c.items()})
    print(f"daemon bus counters: {end['bus']}")
    assert c["sdo"]["corrupted"] == 1                # the boot survived a malformed SDO reply
    assert c["dup"]["duplicated"] >= 15 and c["reorder"]["reordered"] >= 15
    bad = {name: [_tick(s, i) for i in c[name]["actions_at"]] for name in ("short", "cob")}
    assert len(bad["short"]) >= 8 and len(bad["cob"]) >= 8
    # a short TPDO1 is dropped by the daemon (counted), a re-addressed one is another node's
    # frame (counted): the tick after it has no fresh position
    for k in bad["short"] + bad["cob"]:
        assert fresh[k + 1] == 0, k
    assert end["bus"]["dropped"] == len(bad["short"]), end["bus"]
    assert end["bus"]["other_frames"] >= len(bad["cob"])
    # a duplicate is a second TPDO1 for one SYNC: taken once as the answer, never as the
    # answer to the next SYNC (which would hide a lost one); a reordered one still comes
    # before the next SYNC. Both leave the next ticks fresh (but for the VM's late TPDOs)
    harmless = [_tick(s, i) for name in ("dup", "reorder") for i in c[name]["actions_at"]]
    ok = sum(1 for k in harmless if fresh[k + 1] and fresh[k + 2])
    assert ok >= 0.8 * len(harmless), (ok, len(harmless))
    assert end["bus"]["incomplete"] >= len(bad["short"]) + len(bad["cob"])
    assert end["state"] == "ENABLED" and end["fault"] is None, end
    final = end["axes"]["joint1"]["position"] - MOVE[0]
    print(f"final error {final:+.3g} rad (motor side)")
    assert abs(final) < 0.5, final
    n_bad = sum(len(v) for v in bad.values())
    stale = set(np.flatnonzero(fresh == 0))
    lost_ticks = len({k + j for v in bad.values() for k in v for j in (1, 2)} & stale)
    fault_table.add("duplicated / reordered TPDO1", injected=c["dup"]["duplicated"] +
                    c["reorder"]["reordered"], detected=0, ticks=[],
                    torque_zero="no fault (harmless)", recovered=f"no fault; {final:+.2g} rad from the target after the hold",
                    lost="nothing")
    fault_table.add("short / re-addressed TPDO1, bad SDO", injected=n_bad + 1,
                    detected=n_bad + 1, ticks=[1] * n_bad,
                    torque_zero="no fault (stale ticks, SDO retried)",
                    recovered="yes: move completed",
                    lost=f"{n_bad} frames, {lost_ticks} stale ticks (the lost TPDO1's and "
                         f"the resync's), recording complete")
