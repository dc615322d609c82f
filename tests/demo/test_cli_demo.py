"""``servo-rt demo`` without a bus: the planner and offline sections, and what is missing."""
from __future__ import annotations

from pathlib import Path

import pytest

from servo_rt.cli.main import main
from servo_rt.demo import bus


def no_bus(*_a: object, **_k: object) -> bus.BusChoice:
    return bus.BusChoice("none", None, None, "no bus", "no vcan0 interface (...); no private "
                         "network namespace for udp_multicast: needs root")


def test_no_bus_says_what_is_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(bus, "choose_bus", no_bus)
    rc = main(["demo", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 3
    assert out.index("Planner: the paper's nine points") < out.index("Offline simulator only")
    assert "tip acc. RMS 0.82-2 s" in out and "residual ratio trapezoid/septic" in out
    assert "the CAN part did not run" in err and "needs root" in err and "vcan0" in err


def test_offline_flag_exits_0(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                              capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(bus, "choose_bus", no_bus)
    assert main(["demo", "--offline", "--out", str(tmp_path)]) == 0
    assert "Offline simulator only" in capsys.readouterr().out
