"""``servo-rt netns``: commands in a private network namespace (root), background commands
stopped with the main one, its exit status passed on."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from servo_rt.bus.netns import netns_available
from servo_rt.cli.main import main

SERVO_RT = str(Path(sys.executable).with_name("servo-rt"))


def test_without_a_command_it_says_what_to_give(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["netns", "--bg", "sleep 1"]) == 2
    err = capsys.readouterr().err
    assert "COMMAND: give the command to run after --" in err and "servo-rt run" in err


@pytest.mark.skipif(netns_available() is not None, reason=str(netns_available()))
def test_only_loopback_inside_and_the_background_stops_with_the_command(tmp_path: Path) -> None:
    mark = tmp_path / "bg-alive"
    bg = f"while true; do touch {mark}; sleep 0.1; done"
    p = subprocess.run([SERVO_RT, "netns", "--bg", bg, "--bg-delay", "0.3", "--", "sh", "-c",
                        ("ip -o link show | awk -F': ' '{print $2}'; ip route show table all "
                         "| grep -c 224.0.0.0/4; exit 7")],
                       capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode == 7, p.stderr
    lines = p.stdout.split()
    assert lines[0] == "lo" and len(lines) == 2 and int(lines[1]) >= 1   # lo only, multicast route
    assert mark.exists()                                  # the background command ran
    before = mark.stat().st_mtime
    import time

    time.sleep(0.5)
    assert mark.stat().st_mtime == before                 # and was stopped with the command
