"""The simulated drive, driven frame by frame (no bus): CiA 301 SYNC timing, CiA 402
behaviour, fault reactions, determinism; physics checked against closed forms."""
from __future__ import annotations

import math
import struct

import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive import DriveConfig, RigidInertia, SimulatedDrive
from servo_rt.drive.sim import StepRecord

N = 1
J = 1e-4          # kg*m^2
DT = 500e-6       # s, default 0x1006


class Rig:
    def __init__(self, cfg: DriveConfig | None = None) -> None:
        self.records: list[StepRecord] = []
        self.d = SimulatedDrive(N, cfg or DriveConfig(), RigidInertia(J=J),
                                on_step=self.records.append)
        self.now = 0.0
        self.sent: list[tuple[int, bytes]] = []
        self.sent += self.d.boot(self.now)

    def rx(self, cob: int, data: bytes) -> list[tuple[int, bytes]]:
        out = self.d.handle(cob, data, self.now)
        self.sent += out
        return out

    def sync(self) -> list[tuple[int, bytes]]:
        self.now += DT
        out = self.rx(0x080, b"")
        self.sent += self.d.poll(self.now)
        return out

    def rpdo(self, cw: int, torque: int) -> None:
        self.rx(0x200 + N, struct.pack("<Hh", cw, torque))

    def start_and_enable(self) -> None:
        self.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        for cw in (0x06, 0x07, 0x0F):
            self.rpdo(cw, 0)
            self.sync()
        assert self.d.state.name == "OPERATION_ENABLED"

    def emcy_codes(self) -> list[int]:
        return [f.decode_emcy(d).error_code for c, d in self.sent if c == 0x080 + N]


def test_bootup_then_heartbeat() -> None:
    r = Rig()
    assert r.sent == [(0x701, b"\x00")]
    r.now = 0.1
    assert r.d.poll(r.now) == [(0x701, b"\x7f")]       # 0x1017 = 100 ms, pre-operational


def test_no_pdo_before_nmt_start() -> None:
    r = Rig()
    assert r.sync() == []
    r.rx(0x000, f.encode_nmt(f.NmtCommand.START, 0))    # broadcast start
    cobs = [c for c, _ in r.sync()]
    assert cobs == [0x181, 0x281, 0x381]


def test_rpdo_applied_at_the_next_sync() -> None:
    r = Rig()
    r.start_and_enable()
    r.rpdo(0x0F, 300)            # received between SYNC k-1 and SYNC k ...
    assert r.d.od.get(0x6071) == 0
    r.sync()                     # ... applied at SYNC k
    assert r.d.od.get(0x6071) == 300
    assert r.records[-1].torque_cmd == pytest.approx(0.3)
    assert r.records[-2].torque_cmd == 0.0


def test_constant_torque_matches_closed_form() -> None:
    r = Rig()
    r.start_and_enable()
    tau, n = 0.25, 200
    for _ in range(n):
        r.rpdo(0x0F, 250)
        r.sync()
    # torque applied from the first SYNC after the first RPDO: n - 1 full periods by now
    k0 = next(i for i, x in enumerate(r.records) if x.torque_cmd > 0)
    steps = len(r.records) - 1 - k0
    T = steps * DT
    rec = r.records[-1]
    assert rec.motor_q == pytest.approx(0.5 * tau / J * T * T, rel=1e-9)
    assert rec.motor_v == pytest.approx(tau / J * T, rel=1e-9)
    # the TPDO positions are the same state in counts (16384 per motor revolution)
    assert rec.position_counts == round(rec.motor_q / (2 * math.pi) * 16384)


def test_tpdo_contents_by_hand() -> None:
    r = Rig()
    r.start_and_enable()
    out = dict(r.sync())
    sw, pos = struct.unpack("<Hi", out[0x181])
    assert sw == 0x1237          # operation enabled + voltage + remote + follows command
    assert pos == 0
    vel, tq = struct.unpack("<ih", out[0x281])
    assert (vel, tq) == (0, 0)
    assert len(out[0x381]) == 8


def test_rpdo_timeout_faults_with_emcy() -> None:
    r = Rig()
    r.start_and_enable()
    r.rpdo(0x0F, 500)
    r.sync()
    for _ in range(21):          # 0x2011 = 20 SYNCs without RPDO
        r.sync()
    assert r.d.state.name == "FAULT"
    assert 0x8250 in r.emcy_codes()
    assert r.d.od.get(0x6041) & 0x08               # statusword fault bit
    assert r.d.od.get(0x1001) == 0x11
    r.sync()
    assert r.records[-1].torque_cmd == 0.0         # torque off


def test_one_lost_rpdo_is_tolerated() -> None:
    r = Rig()
    r.start_and_enable()
    for k in range(50):
        if k != 25:              # UDP dropped this one: the last value holds
            r.rpdo(0x0F, 100)
        r.sync()
    assert r.d.state.name == "OPERATION_ENABLED" and r.d.stats.rpdo_missed == 1


def test_sync_loss_faults_with_emcy() -> None:
    r = Rig()
    r.start_and_enable()
    r.now += 0.049
    r.sent += r.d.poll(r.now)
    assert r.d.state.name == "OPERATION_ENABLED"
    r.now += 0.002               # > 0x2010 = 50 ms since the last SYNC
    r.sent += r.d.poll(r.now)
    assert r.d.state.name == "FAULT" and 0x8700 in r.emcy_codes()


def test_fault_reset_clears_and_sends_emcy_reset() -> None:
    r = Rig()
    r.start_and_enable()
    r.now += 1.0
    r.sent += r.d.poll(r.now)
    r.rpdo(0x00, 0)
    r.sync()
    r.rpdo(0x80, 0)
    r.sync()
    assert r.d.state.name == "SWITCH_ON_DISABLED"
    assert r.emcy_codes()[-1] == 0x0000 and r.d.od.get(0x1001) == 0


def test_wrong_rpdo_length_counted_with_emcy() -> None:
    r = Rig()
    r.start_and_enable()
    r.rx(0x201, b"\x0f")
    assert r.d.stats.rpdo_length_errors == 1 and r.emcy_codes()[-1] == 0x8210
    assert r.d.state.name == "OPERATION_ENABLED"


def test_quick_stop_brakes_then_disables() -> None:
    r = Rig()
    r.start_and_enable()
    for _ in range(100):
        r.rpdo(0x0F, 200)
        r.sync()
    v0 = r.records[-1].motor_v
    for _ in range(400):
        r.rpdo(0x0B, 0)          # quick stop (bit 2 low)
        r.sync()
        if r.d.state.name != "QUICK_STOP_ACTIVE":
            break
    assert r.d.state.name == "SWITCH_ON_DISABLED"
    assert abs(r.records[-1].motor_v) < 1e-3 * max(1.0, v0)
    assert all(x.torque_cmd <= 0 for x in r.records[-50:])   # braking opposes v > 0


def test_csp_holds_target_position() -> None:
    r = Rig(DriveConfig(csp_kp=0.5, csp_kd=0.01))
    r.d.od.sdo_write(0x6060, 0, b"\x08")
    r.start_and_enable()
    for _ in range(4000):
        r.rx(0x301, struct.pack("<ih", 16384, 0))    # one motor revolution
        r.rpdo(0x0F, 0)
        r.sync()
    assert r.records[-1].motor_q == pytest.approx(2 * math.pi, abs=1e-3)


def test_leaving_operational_when_enabled_faults() -> None:
    r = Rig()
    r.start_and_enable()
    r.rx(0x000, f.encode_nmt(f.NmtCommand.ENTER_PRE_OPERATIONAL, N))
    assert r.d.state.name == "FAULT" and 0x8100 in r.emcy_codes()


def test_transmission_type_every_second_sync() -> None:
    r = Rig()
    r.d.od.sdo_write(0x1802, 2, b"\x02")
    r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
    seen = [0x381 in dict(r.sync()) for _ in range(6)]
    assert seen == [True, False, True, False, True, False]


def test_run_is_deterministic_however_late_the_frames_come() -> None:
    def run(jitter: list[float]) -> list[StepRecord]:
        r = Rig()
        r.start_and_enable()
        for k, late in enumerate(jitter):
            r.now += late        # scheduling delay: wall time moves, physics does not
            r.rpdo(0x0F, 300 if k < 100 else -300)
            r.sync()
        return r.records

    a = run([0.0] * 200)
    b = run([0.003 * ((k * 7919) % 5) for k in range(200)])   # up to 12 ms late, < 0x2010
    assert [(x.k, x.motor_q, x.motor_v, x.torque_cmd) for x in a] == \
        [(x.k, x.motor_q, x.motor_v, x.torque_cmd) for x in b]


def test_reset_node_reboots() -> None:
    r = Rig()
    r.start_and_enable()
    out = r.rx(0x000, f.encode_nmt(f.NmtCommand.RESET_NODE, N))
    assert out == [(0x701, b"\x00")] and r.d.state.name == "SWITCH_ON_DISABLED"
    assert r.d.nmt == f.NmtState.PRE_OPERATIONAL


def test_lost_sync_is_caught_up_by_the_counter() -> None:
    def run(lose: set[int]) -> StepRecord:
        r = Rig()
        r.d.od.sdo_write(0x1019, 0, b"\x05")       # counter 1..5
        r.start_and_enable()
        c = 0
        for k in range(60):
            c = c % 5 + 1
            r.rpdo(0x0F, 200)
            if k in lose:
                continue                           # this SYNC never arrived
            r.now += DT
            r.sent += r.d.handle(0x080, bytes((c,)), r.now)
        return r.records[-1]

    a, b = run(set()), run({10, 11, 30})
    assert (b.k, b.motor_q, b.motor_v) == (a.k, a.motor_q, a.motor_v)


def test_real_plant_model_is_wired_in_and_deterministic() -> None:
    pytest.importorskip("servo_rt.plant")
    from servo_rt.drive.process import make_plant

    def run() -> list[tuple[float, float, float]]:
        cfg = DriveConfig(plant={"model": "hd_arm"})
        recs: list[StepRecord] = []
        d = SimulatedDrive(N, cfg, make_plant(cfg), on_step=recs.append)
        d.boot(0.0)
        d.handle(0x000, b"\x01\x01", 0.0)
        for k in range(300):
            cw = (0x06, 0x07)[k] if k < 2 else 0x0F
            d.handle(0x201, struct.pack("<Hh", cw, 300 if k < 150 else -300), k * DT)
            d.handle(0x080, b"", k * DT)
        return [(r.motor_q, r.link_q, r.link_tip_acc) for r in recs]

    a = run()
    assert a == run()
    assert a[-1][0] > 0.0 and any(abs(x[2]) > 0 for x in a)    # moved, accelerometer live



def test_heartbeat_due_is_the_heartbeat_part_of_poll() -> None:
    """The receive loop asks for due heartbeats between frames (a busy bus must not starve
    them): heartbeat_due gives exactly poll's heartbeat, at the 0x1017 interval."""
    r = Rig()
    r.now = 0.1
    assert r.d.heartbeat_due(r.now) == [(0x701, b"\x7f")]
    assert r.d.heartbeat_due(r.now + 0.05) == []          # 0x1017 = 100 ms
    assert r.d.poll(r.now + 0.05) == []
    assert r.d.heartbeat_due(r.now + 0.1) == [(0x701, b"\x7f")]
