"""servo-rt demo runs the session again after a timing FAULT (a stall of the machine), and only
then; the classification of FAULTs is servo_rt.daemon.state.timing_fault."""
from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import pytest

from servo_rt.daemon.state import timing_fault
from servo_rt.demo import stage
from servo_rt.demo.session import DemoFailure


def _fault(reason: str, detail: str = "") -> dict[str, Any]:
    return {"state": "FAULT", "fault": {"reason": reason, "detail": detail}}


@pytest.mark.parametrize(("status", "timing"), [
    (_fault("overrun", "200 overruns in a row"), True),
    (_fault("feedback-lost", "no TPDO for 20 ticks"), True),
    (_fault("heartbeat-lost", "no heartbeat for 0.1 s"), True),
    (_fault("drive-fault", "drive statusword 0x0208 (fault bit); EMCY 0x8700"), True),
    (_fault("emcy", "EMCY 0x8250 from node 1"), True),
    (_fault("drive-fault", "drive statusword 0x0208 (fault bit); EMCY 0x2310"), False),
    (_fault("following-error", "|0.6| rad > 0.5 rad"), False),
    (_fault("torque-saturated", "at 1.2 N*m for 0.2 s"), False),
    (_fault("internal", "srt_axis_tick returned -3"), False),
    ({"state": "ENABLED", "fault": None}, False),
    ({"state": "MOVING"}, False),
])
def test_timing_fault_names_the_faults_a_stall_causes(status: dict[str, Any],
                                                      timing: bool) -> None:
    got = timing_fault(status)
    assert (got is not None) == timing
    if timing:
        assert got == f"{status['fault']['reason']}: {status['fault']['detail']}"


class _Session:
    """Stands in for DemoSession: each run_moves raises the next scripted failure."""

    script: ClassVar[list[DemoFailure]] = []
    made = 0

    def __init__(self, *_: Any, **__: Any) -> None:
        type(self).made += 1

    def start(self) -> None:
        pass

    def run_moves(self, _specs: Any) -> Any:
        raise type(self).script.pop(0)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def _run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, script: list[DemoFailure],
         capsys: pytest.CaptureFixture[str]) -> tuple[int, int, str, str]:
    monkeypatch.setattr(stage, "DemoSession", _Session)
    _Session.script, _Session.made = list(script), 0
    lines: list[str] = []
    rc = stage.run_stage(tmp_path, "virtual", "x", "virtual", progress=lines.append)
    cap = capsys.readouterr()
    return rc, _Session.made, "\n".join(lines), cap.err


def test_a_timing_fault_starts_a_new_session_and_says_why(monkeypatch, tmp_path, capsys):
    stall = DemoFailure("FAULT during move 1/2 (trapezoid + PID): overrun: 200 overruns in a "
                        "row", timing="overrun: 200 overruns in a row")
    other = DemoFailure("move 2/2 (septic) refused: beyond the position limit")
    rc, made, progress, err = _run(monkeypatch, tmp_path, [stall, other], capsys)
    assert rc == 1 and made == 2                      # retried once, then a real failure
    assert "attempt 1 of 3 ended in a timing FAULT (overrun: 200 overruns in a row)" in progress
    assert "Starting the session again" in progress
    assert "attempt 1 of 3 ended in a timing FAULT" in err and "refused" in err


def test_any_other_failure_ends_the_demo_at_once(monkeypatch, tmp_path, capsys):
    rc, made, progress, err = _run(
        monkeypatch, tmp_path, [DemoFailure("the drive did not boot: no boot-up")], capsys)
    assert rc == 1 and made == 1 and "again" not in progress
    assert "error: the drive did not boot" in err


def test_timing_faults_in_every_attempt_end_the_demo(monkeypatch, tmp_path, capsys):
    stalls = [DemoFailure(f"FAULT {i}", timing="feedback-lost: no TPDO for 20 ticks")
              for i in range(stage.ATTEMPTS)]
    rc, made, _, err = _run(monkeypatch, tmp_path, stalls, capsys)
    assert rc == 1 and made == stage.ATTEMPTS
    assert err.count("ended in a timing FAULT") == stage.ATTEMPTS - 1
    assert f"error: FAULT {stage.ATTEMPTS - 1}" in err
