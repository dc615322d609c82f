"""The simulated drive's cyclic path in C (csrc/drivecycle.c, servo_rt.drive.ccycle), on an
AF_UNIX SOCK_SEQPACKET socketpair carrying struct can_frame records (no root, no bus).

The reference is the pure-Python SimulatedDrive: the same frames in the same order must give
the same TPDO bytes, the same EMCYs and the same step log, bit for bit (the C cycle steps the
same plant with the same torque sequence)."""
from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable
from typing import Any

import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive import DriveConfig, RigidInertia, SimulatedDrive
from servo_rt.drive.ccycle import CSimulatedDrive, DriveCycle
from servo_rt.drive.plant_port import PlantPort
from servo_rt.drive.sim import StepRecord

N = 1
J = 1e-4
DT = 500e-6
CAN_FMT = "=IB3x8s"          # struct can_frame


def _hd_plant(cfg: DriveConfig) -> PlantPort:
    pytest.importorskip("servo_rt.plant")
    from servo_rt.drive.process import make_plant

    return make_plant(cfg)


class PyRig:
    """The reference: SimulatedDrive frame by frame."""

    def __init__(self, cfg: DriveConfig, plant: PlantPort) -> None:
        self.records: list[StepRecord] = []
        self.d = SimulatedDrive(N, cfg, plant, on_step=self.records.append)
        self.now = 0.0
        self.sent: list[tuple[int, bytes]] = list(self.d.boot(self.now))

    def rx(self, cob: int, data: bytes) -> None:
        self.sent += self.d.handle(cob, data, self.now)
        self.sent += self.d.poll(self.now)

    def sync(self, data: bytes = b"") -> None:
        self.now += DT
        self.rx(0x080, data)

    def finish(self) -> None:
        pass


class CRig:
    """CSimulatedDrive + its C cycle served on this thread, one service call per frame."""

    def __init__(self, cfg: DriveConfig, plant: PlantPort) -> None:
        self.master, self.slave = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.master.setblocking(False)
        self.cyc = DriveCycle(self.slave.fileno(), N, plant)
        self.records: list[StepRecord] = []
        self.d = CSimulatedDrive(N, cfg, plant, on_step=self.records.append, cycle=self.cyc)
        self.now = 0.0
        self.sent: list[tuple[int, bytes]] = []
        self._python(self.d.boot(self.now))

    def _python(self, frames: list[tuple[int, bytes]]) -> None:
        for cob, data in frames:          # what the Python thread sends on the same socket
            assert self.cyc.send(cob, data)
        self._collect()

    def _collect(self) -> None:
        while True:
            try:
                rec = self.master.recv(16)
            except BlockingIOError:
                return
            cob, n, data = struct.unpack(CAN_FMT, rec)
            self.sent.append((cob, data[:n]))

    def rx(self, cob: int, data: bytes) -> None:
        self.master.send(struct.pack(CAN_FMT, cob, len(data), data))
        assert self.cyc.service(0) == 0
        self._collect()                   # the C side's frames first: they went out first
        for c, d in self.cyc.pop_rx():
            self._python(self.d.handle(c, d, self.now))
        self._python(self.d.poll(self.now))

    def sync(self, data: bytes = b"") -> None:
        self.now += DT
        self.rx(0x080, data)

    def finish(self) -> None:
        self.cyc.service(0)
        self._python(self.d.poll(self.now))
        self.d.finish()

    def close(self) -> None:
        self.cyc.close()
        self.master.close()
        self.slave.close()


Script = Callable[[Any], None]


def rpdo(r: Any, cw: int, torque: int) -> None:
    r.rx(0x200 + N, struct.pack("<Hh", cw, torque))


def start_and_enable(r: Any) -> None:
    r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
    for cw in (0x06, 0x07, 0x0F):
        rpdo(r, cw, 0)
        r.sync()


def both(script: Script, cfg: DriveConfig | None = None,
         plant: Callable[[DriveConfig], PlantPort] | None = None) -> tuple[PyRig, CRig]:
    cfg = cfg or DriveConfig()
    make = plant or (lambda c: RigidInertia(J=J))
    a, b = PyRig(cfg, make(cfg)), CRig(cfg, make(cfg))
    try:
        for r in (a, b):
            script(r)
            r.finish()
    finally:
        b.close()
    return a, b


def assert_same(a: PyRig, b: CRig) -> None:
    assert b.records == a.records                     # the step log, bit for bit
    assert sorted(b.sent) == sorted(a.sent)           # every frame, bit for bit
    tp = [x for x in a.sent if x[0] in (0x181, 0x281, 0x381)]
    assert [x for x in b.sent if x[0] in (0x181, 0x281, 0x381)] == tp   # TPDOs in order
    assert b.d.state == a.d.state and b.d.fault_reason.split(" for")[0] == \
        a.d.fault_reason.split(" for")[0]


def emcy_codes(r: Any) -> list[int]:
    return [f.decode_emcy(d).error_code for c, d in r.sent if c == 0x080 + N]


# ---------------------------------------------------------------------------- equivalence
def test_statusword_walk_and_torque_steps_equal_python() -> None:
    seen: list[int] = []

    def script(r: Any) -> None:
        r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        for cw in (0x06, 0x07, 0x0F):
            rpdo(r, cw, 0)
            r.sync()
            tp1 = [d for c, d in r.sent if c == 0x181][-1]
            seen.append(struct.unpack("<Hi", tp1)[0])
        for k in range(300):
            rpdo(r, 0x0F, 300 if k < 150 else -250)
            r.sync()

    a, b = both(script)
    assert_same(a, b)
    # statusword after shutdown / switch on / enable operation (+ remote, follows command)
    assert seen[3:] == [0x0221, 0x0233, 0x1237]
    assert b.records[-1].motor_q != 0.0 and b.records[-1].position_counts != 0


def test_hd_arm_plant_equals_python_in_encoder_counts() -> None:
    cfg = DriveConfig(encoder_counts=65536, gear_motor_revs=80, rated_torque_mNm=318,
                      max_torque_permille=3003, plant={"model": "hd_arm"})

    def script(r: Any) -> None:
        start_and_enable(r)
        for k in range(400):
            rpdo(r, 0x0F, int(200 * math.sin(k / 30)))
            r.sync()

    a, b = both(script, cfg, _hd_plant)
    assert_same(a, b)
    assert any(x.link_tip_acc != 0.0 for x in b.records)


def test_torque_is_off_outside_operation_enabled() -> None:
    def script(r: Any) -> None:
        r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        for cw in (0x06, 0x07):
            for _ in range(5):
                rpdo(r, cw, 500)       # a torque command before Operation Enabled
                r.sync()

    a, b = both(script)
    assert_same(a, b)
    assert all(x.torque_cmd == 0.0 for x in b.records) and b.records[-1].motor_q == 0.0


def test_quick_stop_and_csp_equal_python() -> None:
    def script(r: Any) -> None:
        r.rx(0x600 + N, f.sdo_initiate_download(0x6060, 0, b"\x08"))
        start_and_enable(r)
        for _ in range(200):
            r.rx(0x301, struct.pack("<ih", 4096, 0))
            rpdo(r, 0x0F, 0)
            r.sync()
        for _ in range(300):
            rpdo(r, 0x0B, 0)           # quick stop
            r.sync()

    a, b = both(script, DriveConfig(csp_kp=0.5, csp_kd=0.01))
    assert_same(a, b)
    assert b.records[150].mode == 8


def test_sync_counter_gap_steps_the_plant_the_missing_periods() -> None:
    def script(r: Any, lose: frozenset[int]) -> None:
        r.rx(0x600 + N, f.sdo_initiate_download(0x1019, 0, b"\x05"))
        start_and_enable(r)
        c = 3                                       # the enable walk sent 3 plain SYNCs
        for k in range(60):
            c = c % 5 + 1
            rpdo(r, 0x0F, 200)
            if k in lose:
                continue
            r.sync(bytes((c,)))

    full = both(lambda r: script(r, frozenset()))[1]
    a, b = both(lambda r: script(r, frozenset({10, 11, 30})))
    assert_same(a, b)
    assert b.d.stats.syncs_lost == 3
    last, ref = b.records[-1], full.records[-1]
    assert (last.k, last.motor_q, last.motor_v) == (ref.k, ref.motor_q, ref.motor_v)


def test_rpdo_timeout_faults_with_emcy_from_the_c_side() -> None:
    def script(r: Any) -> None:
        start_and_enable(r)
        rpdo(r, 0x0F, 500)
        r.sync()
        for _ in range(22):
            r.sync()

    a, b = both(script)
    assert_same(a, b)
    assert b.d.state.name == "FAULT" and 0x8250 in emcy_codes(b)
    assert b.records[-1].torque_cmd == 0.0 and b.records[-1].statusword & 0x08


def test_fault_reset_and_leaving_operational_equal_python() -> None:
    def script(r: Any) -> None:
        start_and_enable(r)
        r.rx(0x000, f.encode_nmt(f.NmtCommand.ENTER_PRE_OPERATIONAL, N))   # fault 0x8100
        r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        rpdo(r, 0x00, 0)
        r.sync()
        rpdo(r, 0x80, 0)
        r.sync()
        r.rx(0x201, b"\x0f")                         # too short: EMCY 0x8210
        r.sync()

    a, b = both(script)
    assert_same(a, b)
    assert emcy_codes(b) == [0x8100, 0x0000, 0x8210]
    assert b.d.state.name == "SWITCH_ON_DISABLED"


def test_reset_node_reboots_the_c_side() -> None:
    def script(r: Any) -> None:
        start_and_enable(r)
        for _ in range(20):
            rpdo(r, 0x0F, 300)
            r.sync()
        r.rx(0x000, f.encode_nmt(f.NmtCommand.RESET_NODE, N))
        r.sync()                                     # pre-operational: no TPDOs
        r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        r.sync()

    a, b = both(script)
    assert_same(a, b)
    assert b.records[-1].k == 1 and b.records[-1].motor_q == 0.0


def test_sdo_reads_see_the_c_state() -> None:
    def script(r: Any) -> None:
        start_and_enable(r)
        r.rx(0x600 + N, f.sdo_initiate_upload(0x6041, 0))

    a, b = both(script)
    assert_same(a, b)
    reply = [d for c, d in b.sent if c == 0x580 + N][-1]
    assert struct.unpack_from("<H", reply, 4)[0] == 0x1237


# ---------------------------------------------------------------------------- C-only behaviour
def test_non_cyclic_frames_land_in_the_ring() -> None:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    cyc = DriveCycle(b.fileno(), N, RigidInertia(J=J))
    try:
        for cob, data in ((0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00"), (0x702, b"\x05"),
                          (0x000, b"\x01\x00"), (0x123, b"abc")):
            a.send(struct.pack(CAN_FMT, cob, len(data), data))
        assert cyc.service(0) == 0
        got = cyc.pop_rx()
        assert got == [(0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00"), (0x702, b"\x05"),
                       (0x000, b"\x01\x00"), (0x123, b"abc")]
        assert cyc.snapshot().nmt == 5      # the NMT start was also applied at once, in C
    finally:
        cyc.close()
        a.close()
        b.close()


def test_sync_loss_watchdog_in_the_c_thread() -> None:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    cyc = DriveCycle(b.fileno(), N, RigidInertia(J=J))
    d = CSimulatedDrive(N, DriveConfig(sync_timeout_us=20_000), RigidInertia(J=J), cycle=cyc)
    a.setblocking(False)
    try:
        d.boot(0.0)
        assert cyc.start(0) == ""
        frames = [(0x000, f.encode_nmt(f.NmtCommand.START, N))]
        for cw in (0x06, 0x07, 0x0F):
            frames += [(0x201, struct.pack("<Hh", cw, 0)), (0x080, b"")]
        for cob, data in frames:
            a.send(struct.pack(CAN_FMT, cob, len(data), data))
            time.sleep(0.001)
        t0 = time.monotonic()
        ev: list[tuple[int, ...]] = []
        while time.monotonic() - t0 < 2.0 and not ev:
            cyc.wait(0.05)
            ev += cyc.pop_events()
        assert ev and ev[0][2] == 0x8700, ev           # EMCY code from the C side
        assert 0.015 < time.monotonic() - t0 < 1.5
        s = cyc.snapshot()
        assert s.state == 7 and s.obj_i[4] & 0x08      # FAULT, statusword fault bit
        tpdos = []
        while True:
            try:
                tpdos.append(struct.unpack(CAN_FMT, a.recv(16))[0])
            except BlockingIOError:
                break
        assert tpdos.count(0x181) == 3                 # one TPDO1 per SYNC, from the thread
    finally:
        cyc.close()
        a.close()
        b.close()


def test_thread_answers_sync_within_the_period() -> None:
    """Functional only: every SYNC answered by TPDO1 from the C thread, while this Python
    thread holds the GIL in a busy loop (no timing asserted beyond one generous bound)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    cyc = DriveCycle(b.fileno(), N, RigidInertia(J=J))
    d = CSimulatedDrive(N, DriveConfig(), RigidInertia(J=J), cycle=cyc)
    try:
        d.boot(0.0)
        cyc.start(0)
        a.send(struct.pack(CAN_FMT, 0, 2, f.encode_nmt(f.NmtCommand.START, N)))
        time.sleep(0.02)
        n = 0
        for _ in range(50):
            a.send(struct.pack(CAN_FMT, 0x080, 0, b""))
            t0 = time.monotonic()
            x = 0
            while time.monotonic() - t0 < 0.002:      # GIL held: the C thread does not care
                x += 1
            a.settimeout(1.0)
            cobs = {struct.unpack(CAN_FMT, a.recv(16))[0] for _ in range(3)}
            n += cobs == {0x181, 0x281, 0x381}
        assert n == 50
        assert cyc.snapshot().stats.syncs == 50
    finally:
        cyc.close()
        a.close()
        b.close()
