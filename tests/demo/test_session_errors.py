"""The demo session's errors say why: an enable refused because the daemon is in FAULT names
the fault (reason, EMCY code and its name) and shows the daemon's last lines."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from servo_rt.daemon.client import ControlError
from servo_rt.demo.session import DemoFailure, DemoSession


class FaultedClient:
    def enable(self) -> None:
        raise ControlError("state", "enable: not allowed in state FAULT; send fault-reset first")

    def status(self) -> dict[str, Any]:
        return {"state": "FAULT", "fault": {"reason": "emcy", "detail": "EMCY 0x8700 from node 3"}}


def test_enable_refused_in_fault_names_the_fault(tmp_path: Path) -> None:
    s = DemoSession(tmp_path, tmp_path, "socketcan", "vcan0", lambda m: None)
    s.daemon_out.write_text("servo-rt: ready\nERROR servo_rt.daemon: FAULT emcy: EMCY 0x8700\n")
    s.client = FaultedClient()          # type: ignore[assignment]
    with pytest.raises(DemoFailure) as e:
        s.enable_all()
    msg = str(e.value)
    assert "not allowed in state FAULT" in msg
    assert "the daemon is in FAULT: emcy: EMCY 0x8700 (sync loss) from node 3" in msg
    assert "ERROR servo_rt.daemon: FAULT emcy" in msg      # the daemon's own last lines
