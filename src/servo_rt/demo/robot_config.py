"""The daemon configuration of the simulated 6-joint arm, derived from its plant file.

``data/robot6-sim.toml`` is the output of :func:`config_text` for ``data/robot6-plant.toml``
(a test checks that they agree; regenerate with
``python -m servo_rt.demo.robot_config > src/servo_rt/data/robot6-sim.toml``). Per joint,
motor side:

* gear ratio, rated torque, encoder counts: the drive's objects (0x6091, 0x6076, 0x608F);
* the fourth-order feed-forward: the two-mass reduction of the joint's harmonic-drive arm
  (:meth:`HdArmParams.two_mass`, eq. (13): J1 = J_m, J2 = J_l / N^2, k = K1 / N^2, b1 = b_m,
  b2 = b_l / N^2);
* the PID: the rule of ``servo-rt tune`` (:func:`servo_rt.tune.design.design_pid`, rigid-body
  pole placement on J1 + J2, bandwidth below the first anti-resonance, lowered until the
  sampled loop with one period of transport delay has >= 45 deg phase and >= 6 dB gain
  margin) on the linearised joint (:meth:`TwoMass.from_hd_arm`); the integral clamp holds the
  joint's gravity moment;
* limits: the drive's peak torque; position +-pi at the link; velocity and acceleration from
  the motor's rated speed and the joint's torque over its inertia.

Two joints per bus fit 1 ms at 1 Mbit/s (not 0.5 ms: :mod:`servo_rt.bus.plan`), so the period
is 1 ms.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from servo_rt.drive.config import DriveConfig, PlantFile
from servo_rt.drive.process import make_node_plants
from servo_rt.errors import InputError
from servo_rt.plant import HdArmParams
from servo_rt.tune.design import PidDesign, design_pid_at
from servo_rt.tune.model import TwoMass

PERIOD = 0.001                                     # s: two joints per bus at 1 Mbit/s
GROUPS = ("239.74.163.2", "239.74.163.3", "239.74.163.4")
PORTS = (43120, 43121, 43122)                      # one UDP port per bus (IP_MULTICAST_ALL)
RATED_SPEED = 314.0                                # rad/s motor side: 3000 rpm servo motors
SOCKET = "/tmp/servo-rt-robot6.sock"


@dataclass(frozen=True)
class Timeouts:
    """Watchdogs of the generated configuration (defaults: a shared VM, at 1 ms)."""

    heartbeat_s: float = 0.5          # s without a drive's heartbeat before FAULT
    sync_s: float = 0.2               # s without SYNC before the drive faults (0x2010)
    feedback_ticks: int = 20          # ticks without a TPDO before FAULT
    following_error_rad: float = 5.0  # rad, motor side
    overrun_fault_after: int = 200    # late cycles in a row before FAULT (0: never)


@dataclass(frozen=True)
class RobotJoint:
    """One joint of the plant file with the model the daemon's numbers come from."""

    name: str
    node_id: int
    bus: int
    drive: DriveConfig
    params: HdArmParams

    @property
    def gear(self) -> float:
        return self.drive.gear_motor_revs / self.drive.gear_shaft_revs

    @property
    def model(self) -> TwoMass:
        return TwoMass.from_hd_arm(self.params)

    @property
    def gravity_nm(self) -> float:
        """Largest gravity moment, N*m motor side."""
        return self.params.mgl / self.gear


def robot_joints(pf: PlantFile) -> list[RobotJoint]:
    out = []
    for node, plant in zip(pf.nodes, make_node_plants(pf), strict=True):
        params = getattr(getattr(plant.plant, "plant", None), "params", None)
        if not isinstance(params, HdArmParams):
            raise InputError(f"{pf.where}: {node.table}: the robot configuration needs "
                             f"model = \"hd_arm\" joints")
        out.append(RobotJoint(node.name, node.node_id, node.bus, node.drive, params))
    return out


def joint_pid(j: RobotJoint, period: float = PERIOD) -> PidDesign:
    tau_max = j.params.tau_max
    return design_pid_at(j.model, period, i_limit_nm=min(tau_max, max(0.3, 2.0 * j.gravity_nm)),
                         out_limit_nm=tau_max)


def _num(x: float) -> str:
    return repr(float(x))


def _axis_lines(j: RobotJoint, period: float, to: Timeouts) -> list[str]:
    d = j.drive
    tm = j.params.two_mass()
    pid = joint_pid(j, period)
    J = tm.J1 + tm.J2
    tau_max = j.params.tau_max
    acc = 0.5 * (tau_max - j.gravity_nm) / J                  # half the torque for the move
    f_bw = pid.bandwidth_hz
    m = pid.margins
    return [
        "",
        "[[axes]]",
        f'name = "{j.name}"',
        f"node_id = {j.node_id}",
        f'bus = "can{j.bus}"',
        'mode = "cst"',
        'side = "motor"',
        f"gear_ratio = {_num(j.gear)}{' ' * 8}# 0x6091",
        f"rated_torque_nm = {_num(d.rated_torque_mNm / 1000)}        # N*m (0x6076)",
        (f"heartbeat_timeout_s = {_num(to.heartbeat_s)}       # s: a shared VM stalls; 0.1 on a "
        "motion-control PC"),
        (f"sync_timeout_s = {_num(to.sync_s)}            # s without SYNC before the drive "
        "faults (0x2010)"),
        "",
        "[axes.encoder]",
        f"counts_per_rev = {d.encoder_counts}      # 0x608F:1, per motor revolution",
        'side = "motor"',
        "",
        (f"[axes.pid]                      # pole placement at {f_bw:.3g} Hz on J1 + J2: "
         f"PM {m.phase_margin_deg:.0f} deg, GM {m.gain_margin_db:.1f} dB"),
        f"kp = {_num(pid.pid.kp)}       # N*m/rad",
        f"ki = {_num(pid.pid.ki)}       # N*m/(rad*s)",
        f"kd = {_num(pid.pid.kd)}       # N*m*s/rad",
        f"d_tau = {_num(pid.pid.d_tau)}  # s",
        (f"i_limit = {_num(pid.pid.i_limit)}  # N*m: holds the gravity moment "
         f"{j.gravity_nm:.3g} N*m"),
        "",
        "[axes.feedforward]              # eq. (13) of the joint, motor side",
        "enabled = true",
        'reference = "load"',
        f"J1 = {_num(tm.J1)}       # kg*m^2",
        f"J2 = {_num(tm.J2)}       # kg*m^2, J_l / N^2",
        f"b1 = {_num(tm.b1)}       # N*m*s/rad",
        f"b2 = {_num(tm.b2)}       # N*m*s/rad",
        f"k = {_num(tm.k)}        # N*m/rad, K1 / N^2",
        "",
        "[axes.limits]                   # motor side",
        f"position_min_rad = {_num(-math.pi * j.gear)}   # -pi at the link",
        f"position_max_rad = {_num(math.pi * j.gear)}",
        f"velocity_rad_s = {_num(RATED_SPEED)}",
        f"acceleration_rad_s2 = {_num(round(acc, -1))}",
        "jerk_rad_s3 = 1.0e8",
        f"torque_nm = {_num(tau_max)}    # the drive's peak (0x6072 x 0x6076)",
        f"following_error_rad = {_num(to.following_error_rad)}",
        "torque_saturation_s = 0.2",
    ]


def config_text(pf: PlantFile, period: float = PERIOD, plant_name: str = "robot6-plant.toml",
                *, interface: str = "udp_multicast", channels: Sequence[str] = GROUPS,
                timeouts: Timeouts = Timeouts(), socket: str = SOCKET,
                mlockall: bool = True) -> str:
    """The daemon configuration (TOML text); bus b on ``channels[b]`` (udp_multicast: the
    port ``PORTS[b]`` too)."""
    joints = robot_joints(pf)
    buses = sorted({j.bus for j in joints})
    to = timeouts
    lines = [
        "# servo-rt daemon configuration of the simulated 6-joint arm (data/" + plant_name + "):",
        "# six harmonic-drive joints on three CAN buses, two per bus, the servo cycle at",
        (f"# {period * 1e3:g} ms. GENERATED by `python -m servo_rt.demo.robot_config` from "
         "the plant file"),
        "# (servo_rt/demo/robot_config.py says where every number comes from); motor side",
        "# throughout. `servo-rt demo --robot` runs it; by hand, in a private network namespace:",
        "#   for b in 0 1 2; do servo-rt plant --config robot6-plant.toml --bus $b \\",
        "#       --interface udp_multicast --channel 239.74.163.$((b+2)) --port $((43120+b)) & done",
        "#   servo-rt run --config robot6-sim.toml",
        "# On a machine with SocketCAN: interface = \"socketcan\", channel = \"vcan0\"..\"vcan2\".",
        "",
        "[loop]",
        f"period_s = {_num(period)}",
        'overrun = "catch-up"            # the simulated drives step once per SYNC',
        f"overrun_fault_after = {to.overrun_fault_after}",
        "rt_priority = 80",
        "cpu = -1",
        f"mlockall = {'true' if mlockall else 'false'}",
        "switch_interval_s = 0.00002",
        (f"feedback_timeout_ticks = {to.feedback_ticks}     # a shared VM; 3 on a motion-control "
        "PC"),
        "tpdo_wait = 0.9",
        "wake_early_us = 50              # us: wake early, spin to the deadline (see axis-sim.toml)",
        'exchange = "auto"',
        "",
        "[control]",
        f'socket = "{socket}"',
        "mode = 0o660",
        "max_line_bytes = 65536",
        "max_clients = 16",
        "",
        "[telemetry]",
        'file = ""',
        "decimation = 1",
        "ring_s = 10.0",
    ]
    for b in buses:
        lines += ["", "[[buses]]", f'name = "can{b}"', f'interface = "{interface}"',
                  f'channel = "{channels[b]}"', "bitrate = 1000000"]
        if interface == "udp_multicast":
            lines.append(f"options = {{ port = {PORTS[b]} }}")
    for j in joints:
        lines += _axis_lines(j, period, to)
    return "\n".join(lines) + "\n"


def shipped_paths() -> tuple[Path, Path]:
    from importlib import resources

    data = Path(str(resources.files("servo_rt") / "data"))
    return data / "robot6-plant.toml", data / "robot6-sim.toml"


def main() -> int:
    plant, _ = shipped_paths()
    sys.stdout.write(config_text(PlantFile.load(plant)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
