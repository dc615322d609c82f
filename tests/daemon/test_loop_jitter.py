"""Benchmark plumbing (parsing, report, a tiny run for structure only) and `servo-rt ctl`."""
from __future__ import annotations

import json

import numpy as np
import pytest

from servo_rt.bench import loop_jitter as jitter
from servo_rt.cli.cmd_ctl import parse_waypoint_arg
from servo_rt.cli.main import main
from servo_rt.daemon.controller import FakeController
from servo_rt.daemon.rt import LatencyStats
from servo_rt.daemon.server import ControlServer
from servo_rt.errors import InputError

CT_OUT = """# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000005
000002 000090
000010 000004
# Total: 000000100
# Min Latencies: 00001
# Avg Latencies: 00002
# Max Latencies: 00250
# Histogram Overflows: 00001
"""


def test_parse_cyclictest_histogram_and_stats():
    hist, over, mx = jitter.parse_cyclictest_histogram(CT_OUT)
    assert hist == {1: 5, 2: 90, 10: 4} and over == 1 and mx == 250.0
    s = jitter._hist_stats(hist, over, mx)
    assert s.n == 100 and s.p50_us == 2 and s.p99_us == 10 and s.p999_us == 250
    assert s.min_us == 1 and s.max_us == 250


def test_latency_stats_nearest_rank():
    s = LatencyStats.from_samples(np.arange(1, 1001) * 1000)
    assert (s.p50_us, s.p99_us, s.p999_us, s.max_us) == (500, 990, 999, 1000)


def test_tiny_run_report_structure(tmp_path):
    rep = jitter.run_benchmark(0.001, 0.02, busy=1, priority=0, mlock=False, cyclictest=False,
                               dma_latency=False)
    assert [r.name for r in rep.results] == ["bare C", "servo thread", "servo thread + 1 busy"]
    # the bare loop runs exactly n ticks; the servo thread at least n (it is stopped from
    # outside once it has done them)
    assert rep.results[0].ticks == 20 and all(r.ticks >= 20 for r in rep.results[1:])
    text = rep.table()
    assert "ratio to the bare C loop" in text and "servo thread + 1 busy" in text
    out = tmp_path / "r.json"
    rep.write_json(out)
    doc = json.loads(out.read_text())
    assert set(doc["ratios_to_bare"]) == {"servo thread", "servo thread + 1 busy"}
    assert doc["results"][1]["wake_us"]["n"] >= 20 and doc["results"][0]["histogram_us"]


def test_waypoint_arguments():
    assert parse_waypoint_arg("1.5:0.5", "w") == {"q": 1.5, "T": 0.5}
    assert parse_waypoint_arg("1,,null,0,2", "w") == {"q": 1.0, "v": None, "a": None,
                                                      "j": 0.0, "T": 2.0}
    with pytest.raises(InputError, match="w: T is required"):
        parse_waypoint_arg("1:", "w")
    with pytest.raises(InputError, match="w: expected q:T or q,v,a,j,T"):
        parse_waypoint_arg("1,2", "w")
    with pytest.raises(InputError, match="w: q: not a number: 'x'"):
        parse_waypoint_arg("x:1", "w")


def test_ctl_against_a_fake_daemon(sockdir, capsys):
    path = str(sockdir / "ctl.sock")
    fake = FakeController()
    with ControlServer(fake, path):
        assert main(["ctl", "--socket", path, "move", "1:0.5"]) == 1
        assert "enable first" in capsys.readouterr().err
        assert main(["ctl", "--socket", path, "enable"]) == 0
        assert main(["ctl", "--socket", path, "move", "1:0.5", "0,,,,0.5"]) == 0
        assert json.loads(capsys.readouterr().out.splitlines()[-1])["queue_depth"] == 2
        assert main(["ctl", "--socket", path, "append", "7:1"]) == 1
        assert "beyond the position limits" in capsys.readouterr().err
        assert main(["ctl", "--socket", path, "status"]) == 0
        assert "state MOVING" in capsys.readouterr().out
        assert main(["ctl", "--socket", path, "raw", '{"id": 1, "cmd": "nope"}']) == 1
        assert "unknown-command" in capsys.readouterr().out
        assert main(["ctl", "--socket", path, "move"]) == 2          # no waypoints: InputError
    assert main(["ctl", "--socket", str(sockdir / "none.sock"), "ping"]) == 1
    assert "cannot connect" in capsys.readouterr().err


def test_ctl_move_options_reach_the_daemon(sockdir, capsys):
    path = str(sockdir / "ctl.sock")
    fake = FakeController()
    with ControlServer(fake, path):
        assert main(["ctl", "--socket", path, "enable"]) == 0
        assert main(["ctl", "--socket", path, "move", "--profile", "trapezoid", "--accel",
                     "20000", "--no-ff", "2:0.82"]) == 0
        assert fake.last_options == {"profile": "trapezoid", "accel": 20000.0,
                                     "feedforward": False}
    fake = FakeController()
    with ControlServer(fake, path):
        assert main(["ctl", "--socket", path, "enable"]) == 0
        assert main(["ctl", "--socket", path, "move", "1:0.5"]) == 0
        # no option given: the daemon's defaults (the protocol fills in profile septic)
        assert {k: v for k, v in fake.last_options.items() if k != "profile"} == {}
        assert fake.last_options.get("profile", "septic") == "septic"
        assert main(["ctl", "--socket", path, "append", "--more", "1:0.5"]) == 0
        assert fake.last_options.get("more") is True and "feedforward" not in fake.last_options
    capsys.readouterr()
    # argparse: exit 2, one line that names the choice
    assert main(["ctl", "--socket", path, "move", "--profile", "scurve", "1:0.5"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'scurve'" in err and err.count("\n") == 1
