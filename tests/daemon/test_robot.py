"""A robot in one process, no root: three joints of the example's harmonic-drive arm on two
python-can ``virtual`` buses (j1 and j2, nodes 1 and 2, on bus A; j3, node 1, on bus B), each
drive an in-process SimulatedDrive (tests/virtual_drive.py), the daemon's servo thread reaching
both buses through the Python transport. Checked: one enable for the robot; a joint-space move
starts and ends every joint on the same tick and arrives at each target; a request that breaks
one joint's limit is refused whole (no joint's queue changes); a fault on one joint stops every
joint of its group in the same cycle, and `status` names the joint and the reason."""
from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_rt.core import lib
from servo_rt.daemon.config import example_config_path, load_config
from servo_rt.daemon.protocol import Waypoint
from servo_rt.daemon.runtime import Daemon
from servo_rt.daemon.state import CommandRefused
from servo_rt.drive import DriveConfig
from servo_rt.drive.process import make_plant

from ..virtual_drive import VirtualDrive, skip_if_starved

PLANT_TOML = example_config_path().with_name("plant-sim.toml")
# Two axes on a bus fit 1 ms at 1 Mbit/s, not 0.5 ms (servo_rt.bus.plan). Everything here is
# Python but the servo thread (three drives, two transports), on a loaded 2-core machine: 2 ms,
# and gains for it with one period of transport delay and the late answers of the Python
# drives: a rigid-body pole placement at 3 Hz, zeta 0.7, on J = J1 + J2 (motor side, kg*m^2);
# a following-error limit of 10 rad
PERIOD = 0.002
_J = 9.21e-6 + 2.56921875e-5
_W = 2 * math.pi * 3.0


class Robot:
    def __init__(self, tmp_path: Path) -> None:
        drive_cfg = DriveConfig.load(PLANT_TOML)
        a1 = VirtualDrive(drive_cfg, 1, make_plant(drive_cfg))
        a2 = VirtualDrive(drive_cfg, 2, make_plant(drive_cfg), channel=a1.channel)
        b1 = VirtualDrive(drive_cfg, 1, make_plant(drive_cfg))
        self.drives = {"j1": a1, "j2": a2, "j3": b1}
        cfg = load_config(str(example_config_path()))
        bus = cfg.bus
        ax = replace(cfg.axes[0], heartbeat_timeout_s=5.0, sync_timeout_s=5.0)
        assert ax.pid is not None
        ax = replace(ax, pid=replace(ax.pid, kp=_J * _W**2, ki=_J * _W**3 / 10,
                                     kd=2 * 0.7 * _J * _W, d_tau=PERIOD),
                     limits=replace(ax.limits, following_error_rad=10.0))
        self.cfg = replace(
            cfg,
            buses=(replace(bus, name="A", interface="virtual", channel=a1.channel),
                   replace(bus, name="B", interface="virtual", channel=b1.channel)),
            axes=(replace(ax, name="j1", node_id=1, bus="A"),
                  replace(ax, name="j2", node_id=2, bus="A"),
                  replace(ax, name="j3", node_id=1, bus="B")),
            loop=replace(cfg.loop, rt_priority=0, mlockall=False, period_s=PERIOD,
                         exchange="python", overrun="skip", overrun_fault_after=0,
                         feedback_timeout_ticks=50),
            control=replace(cfg.control, socket=str(tmp_path / "ctl.sock")),
            telemetry=replace(cfg.telemetry, file=""))
        self.buses = {"A": a1.client_bus(), "B": b1.client_bus()}
        self.d = Daemon(self.cfg, self.buses)

    def wait(self, states: tuple[str, ...], timeout: float = 15.0) -> dict[str, Any]:
        end = time.monotonic() + timeout
        st = self.d.status()
        while st["state"] not in states and time.monotonic() < end:
            time.sleep(0.01)
            st = self.d.status()
        return st

    def close(self) -> None:
        self.d.shutdown(timeout=2.0)
        for b in self.buses.values():
            b.shutdown()
        for v in self.drives.values():
            v.close()


@pytest.fixture
def robot(tmp_path: Path) -> Any:
    r = Robot(tmp_path)
    r.d.start(boot_timeout=5.0)
    yield r
    r.close()


def test_a_joint_space_move_starts_and_ends_every_joint_together(robot: Robot) -> None:
    d = robot.d
    d.enable(None, timeout=10.0)
    st = d.status()
    q0 = {n: a["position"] for n, a in st["axes"].items()}
    assert set(q0) == {"j1", "j2", "j3"} and st["state"] == "ENABLED"
    target = {"j1": q0["j1"] + 2.0, "j2": q0["j2"] - 1.0, "j3": q0["j3"] + 0.5}
    reply = d.move(None, [], joints={n: [Waypoint(target[n] - 0.3 * (target[n] - q0[n]), 0.3),
                                         Waypoint(target[n], 0.4)] for n in target})
    assert reply["joints"] == ["j1", "j2", "j3"]
    # every joint's queue ends at the same time (the same knot times), the move's end
    ends = {j.name: j.axis.queue_end[0] for j in d.joints}
    assert len(set(ends.values())) == 1 and ends["j1"] == pytest.approx(reply["t_end"])
    st = robot.wait(("ENABLED", "FAULT"))
    if st["state"] != "ENABLED":
        skip_if_starved(st, "the joint-space move")
    assert st["state"] == "ENABLED", st
    end = time.monotonic() + 5.0          # the arm settles on the held references
    while time.monotonic() < end and any(abs(a["position"] - target[n]) >= 0.05
                                         for n, a in st["axes"].items()):
        time.sleep(0.05)
        st = d.status()
    if any(abs(a["position"] - target[n]) >= 0.05 for n, a in st["axes"].items()):
        skip_if_starved(st, "the joint-space move")
    for n, a in st["axes"].items():
        assert a["reference"] == pytest.approx(target[n], abs=1e-9)
        assert abs(a["position"] - target[n]) < 0.05, (n, a)
    assert all(st["axes"][n]["bus"] == b for n, b in (("j1", "A"), ("j2", "A"), ("j3", "B")))


def test_one_joint_beyond_its_limit_refuses_the_whole_move(robot: Robot) -> None:
    d = robot.d
    d.enable(None, timeout=10.0)
    lim = robot.cfg.axes[1].limits
    before = {j.name: (j.axis.queue_end, j.axis.depth) for j in d.joints}
    with pytest.raises(CommandRefused, match="j2: the planned path exceeds the velocity limit"):
        d.move(None, [], joints={"j1": [Waypoint(1.0, 0.5)],
                                 "j2": [Waypoint(lim.velocity_rad_s * 0.45, 0.5)],
                                 "j3": [Waypoint(0.5, 0.5)]})
    assert {j.name: (j.axis.queue_end, j.axis.depth) for j in d.joints} == before
    assert d.status()["state"] == "ENABLED"


def test_a_fault_on_one_joint_stops_the_robot_in_the_same_cycle(robot: Robot) -> None:
    d = robot.d
    d.enable(None, timeout=10.0)
    robot.drives["j3"].close()           # bus B falls silent: j3 loses its feedback
    st = robot.wait(("FAULT",))
    assert st["state"] == "FAULT", st
    if not str(st["fault"]["detail"]).startswith("joint j3:"):
        skip_if_starved(st, "the fault on j3")      # another joint's Python drive went first
    assert st["fault"]["reason"] == "feedback-lost"
    assert st["fault"]["detail"].startswith("joint j3: no TPDO for 50 ticks")
    servo = d.servo
    assert servo is not None
    a = [servo.axis_status(j.index) for j in d.joints]
    assert [x.fault for x in a] == [lib.SRT_FAULT_GROUP, lib.SRT_FAULT_GROUP,
                                    lib.SRT_CAN_GUARD_FEEDBACK]
    assert a[0].fault_axis == a[1].fault_axis == d.joints[2].index
    assert a[0].fault_tick == a[1].fault_tick == a[2].fault_tick
    assert all(x.tau == 0.0 for x in a)


def test_a_stop_brings_every_joint_to_rest_over_the_same_time(robot: Robot) -> None:
    d = robot.d
    d.enable(None, timeout=10.0)
    st = d.status()
    q0 = {n: a["position"] for n, a in st["axes"].items()}
    # different distances: each joint alone would stop over a different time
    dist = {"j1": 2.0, "j2": -1.0, "j3": 0.5}
    d.move(None, [], joints={n: [Waypoint(q0[n] + x, 1.0)] for n, x in dist.items()})
    time.sleep(0.4)
    d.stop(None)
    st = robot.wait(("ENABLED", "FAULT"))
    if st["state"] != "ENABLED":
        skip_if_starved(st, "the stop")
    assert st["state"] == "ENABLED", st
    ends = {j.name: j.axis.queue_end[0] for j in d.joints}     # the stop segments' ends
    assert len(set(ends.values())) == 1, ends
    for n, a in st["axes"].items():
        assert a["velocity_ref"] == 0.0
        assert abs(a["reference"] - q0[n]) < abs(dist[n])           # stopped on the way


def _spy_pushes(d: Daemon, monkeypatch: pytest.MonkeyPatch) -> dict[str, list[Any]]:
    """The segment tables each joint's queue receives (still pushed to the servo thread)."""
    got: dict[str, list[Any]] = {j.name: [] for j in d.joints}
    for j in d.joints:
        real = j.axis.push

        def push(table: Any, _real: Any = real, _name: str = j.name) -> Any:
            got[_name].append(table)
            return _real(table)

        monkeypatch.setattr(j.axis, "push", push)
    return got


def _septic_peaks(d: float, T: float) -> tuple[float, float, float]:
    """|v|, |a|, |jerk| peaks of the rest-to-rest septic q = d (35 s^4 - 84 s^5 + 70 s^6 -
    20 s^7), s = t / T: the closed form, sampled finely."""
    s = np.linspace(0.0, 1.0, 200_001)
    p = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20]) * d
    return tuple(float(np.max(np.abs(p.deriv(n)(s)))) / T**n for n in (1, 2, 3))  # type: ignore[return-value]


def test_time_scaling_stretches_the_request_to_the_tightest_joint(
        robot: Robot, monkeypatch: pytest.MonkeyPatch) -> None:
    """A one-waypoint joint-space move whose j2 leg is twice too fast for j2's velocity
    limit: with time_scale the durations stretch by the factor the closed-form septic's
    velocity peak asks for (the other limits are far), every joint arrives together, and j2's
    planned path peaks at its limit; without time_scale it is refused."""
    d = robot.d
    d.enable(None, timeout=10.0)
    q0 = {n: a["reference"] for n, a in d.status()["axes"].items()}
    lim = robot.cfg.axes[1].limits
    T = 0.5
    dist = {"j1": 1.0, "j2": 2 * lim.velocity_rad_s * T * 16 / 35, "j3": -0.5}
    wps = {n: [Waypoint(q0[n] + x, T)] for n, x in dist.items()}
    with pytest.raises(CommandRefused, match="j2: the planned path exceeds the velocity"):
        d.move(None, [], joints=wps)
    spy = _spy_pushes(d, monkeypatch)
    reply = d.move(None, [], options={"time_scale": True}, joints=wps)
    v_peak, a_peak, j_peak = _septic_peaks(dist["j2"], T)
    want = max(v_peak / lim.velocity_rad_s, math.sqrt(a_peak / lim.acceleration_rad_s2),
               (j_peak / lim.jerk_rad_s3) ** (1 / 3))
    assert want == pytest.approx(2.0, rel=1e-3)          # the velocity decides
    print(f"\ntime scale {reply['time_scale']:.5f} (closed form {want:.5f})")
    assert reply["time_scale"] == pytest.approx(want, rel=2e-3)
    assert reply["t_end"] - reply["t_start"] == pytest.approx(T * reply["time_scale"], rel=1e-9)
    ends = {j.name: j.axis.queue_end[0] for j in d.joints}
    assert len(set(ends.values())) == 1
    tab = spy["j2"][0]
    t = np.linspace(tab.t_start, tab.t_end, 20001)
    v = np.abs(tab.evaluate(t, order=1)[:, 1])
    assert v.max() <= lim.velocity_rad_s and v.max() == pytest.approx(lim.velocity_rad_s,
                                                                      rel=2e-3)


def test_a_coordinated_trapezoid_gives_every_joint_the_same_ramp(
        robot: Robot, monkeypatch: pytest.MonkeyPatch) -> None:
    """profile trapezoid with ramp: every joint accelerates for the same time, each with the
    acceleration |d| / (ramp (T - ramp)) that reaches its target at T."""
    d = robot.d
    d.enable(None, timeout=10.0)
    q0 = {n: a["reference"] for n, a in d.status()["axes"].items()}
    spy = _spy_pushes(d, monkeypatch)
    T, ramp = 0.6, 0.05
    dist = {"j1": 2.0, "j2": -1.0, "j3": 0.5}
    d.move(None, [], options={"profile": "trapezoid", "ramp": ramp, "feedforward": False},
           joints={n: [Waypoint(q0[n] + x, T)] for n, x in dist.items()})
    for n, x in dist.items():
        tab = spy[n][0]
        assert tab.t_end - tab.t_start == pytest.approx(T)
        t = np.linspace(tab.t_start, tab.t_end, 6001)
        st = tab.evaluate(t, order=2)
        accel = np.abs(st[:, 2])
        assert accel.max() == pytest.approx(abs(x) / (ramp * (T - ramp)), rel=1e-9)
        moving = t[accel > 0] - tab.t_start                 # ramps: [0, ramp], [T - ramp, T]
        assert moving.min() < 1e-3 and ramp - 1e-3 < moving[moving < T / 2].max() <= ramp
        assert st[-1, 0] == pytest.approx(q0[n] + x, abs=1e-9)
