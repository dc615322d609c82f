"""Several CiA 402 nodes on one bus (``servo-rt plant`` with a ``[[nodes]]`` file).

The C path: the nodes' DriveCycles in one srt_dc_group (one reader of the fd) on an AF_UNIX
SOCK_SEQPACKET socketpair carrying struct can_frame records, served one call at a time on
this thread (no root, no bus). The Python path: SimulatedDrives side by side, every frame to
each (servo_rt.drive.process.run_drives), also on python-can's ``virtual`` bus. References:
each node's offline plant stepped with the torques the node applied (equal encoder counts),
and the pure-Python path frame by frame (the C group must send the same frames)."""
from __future__ import annotations

import dataclasses
import socket
import struct
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive.config import PlantFile
from servo_rt.drive.plant_port import PlantPort
from servo_rt.drive.process import Node, make_node_plants, make_plant, run_drives
from servo_rt.drive.sim import SimulatedDrive, StepRecord
from servo_rt.errors import InputError

DATA = Path(__file__).resolve().parents[2] / "src" / "servo_rt" / "data"
ROBOT = DATA / "robot6-plant.toml"
CAN_FMT = "=IB3x8s"          # struct can_frame
DT = 500e-6

THREE = """
[drive]
rated_torque_mNm = 500        # mN*m
[plant]
model = "rigid"
J = 1e-4                      # kg*m^2

[[nodes]]
node_id = 1
name = "a"
[nodes.plant]
J = 2e-4

[[nodes]]
node_id = 2
name = "b"
[nodes.drive]
encoder_counts = 4096
gear_motor_revs = 50

[[nodes]]
node_id = 7
name = "c"
[nodes.drive]
serial = 77
[nodes.plant]
model = "hd_arm"
substeps = 4
K1 = 5000.0
"""


def three_nodes(tmp_path: Path) -> list[Node]:
    pytest.importorskip("servo_rt.plant")
    p = tmp_path / "three.toml"
    p.write_text(THREE)
    return make_node_plants(PlantFile.load(p))


def robot_bus(bus: int) -> list[Node]:
    pytest.importorskip("servo_rt.plant")
    pf = PlantFile.load(ROBOT)
    return make_node_plants(pf, pf.on_bus(bus))


def fresh(nodes: list[Node], where: str = "t.toml") -> list[Node]:
    """The same nodes with new plants (each rig steps its own), SYNC watchdog 0x2010 off.

    The rigs step simulated time by hand; the C watchdog counts wall time, so a slow
    machine between two of the rig's SYNCs would fault the enabled node (a CI run did)."""
    return [Node(n.node_id, dataclasses.replace(n.cfg, sync_timeout_us=0), make_plant(n.cfg),
                 n.name) for n in nodes]


class PyRig:
    """The reference: SimulatedDrives side by side, every frame to each, in node order."""

    def __init__(self, nodes: list[Node]) -> None:
        self.records: dict[int, list[StepRecord]] = {n.node_id: [] for n in nodes}
        self.drives = [SimulatedDrive(n.node_id, n.cfg, n.plant,
                                      on_step=self.records[n.node_id].append) for n in nodes]
        self.now = 0.0
        self.sent: list[tuple[int, bytes]] = []
        for d in self.drives:
            self.sent += d.boot(self.now)

    def rx(self, cob: int, data: bytes) -> None:
        for d in self.drives:
            self.sent += d.handle(cob, data, self.now)
        for d in self.drives:
            self.sent += d.poll(self.now)

    def sync(self) -> None:
        self.now += DT
        self.rx(0x080, b"")

    def close(self) -> None:
        pass


class CGroupRig:
    """CSimulatedDrives in one DriveCycleGroup, served on this thread one call per frame."""

    def __init__(self, nodes: list[Node]) -> None:
        from servo_rt.drive.ccycle import CSimulatedDrive, DriveCycle, DriveCycleGroup

        self.master, self.slave = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.master.setblocking(False)
        self.cycles = [DriveCycle(self.slave.fileno(), n.node_id, n.plant) for n in nodes]
        self.group = DriveCycleGroup(self.cycles)
        self.records: dict[int, list[StepRecord]] = {n.node_id: [] for n in nodes}
        self.drives = [CSimulatedDrive(n.node_id, n.cfg, n.plant,
                                       on_step=self.records[n.node_id].append, cycle=c)
                       for n, c in zip(nodes, self.cycles)]
        self.now = 0.0
        self.sent: list[tuple[int, bytes]] = []
        for d in self.drives:
            self._python(d.boot(self.now))

    def _python(self, frames: list[tuple[int, bytes]]) -> None:
        for cob, data in frames:
            assert self.cycles[0].send(cob, data)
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
        assert self.group.service(0) == 0
        self._collect()
        for d in self.drives:
            for c, dd in d.cyc.pop_rx():
                self._python(d.handle(c, dd, self.now))
        for d in self.drives:
            self._python(d.poll(self.now))

    def sync(self) -> None:
        self.now += DT
        self.rx(0x080, b"")

    def close(self) -> None:
        self.group.service(0)
        for d in self.drives:
            self._python(d.poll(self.now))
            d.finish()
        self.group.close()
        self.master.close()
        self.slave.close()


def tpdo1(rig: Any, start: int, node_id: int) -> list[tuple[int, int]]:
    """(statusword, position counts) of node_id's TPDO1s sent since rig.sent[start]."""
    return [struct.unpack("<Hi", d) for c, d in rig.sent[start:] if c == 0x180 + node_id]


def sdo_upload(rig: Any, node_id: int, index: int, sub: int) -> int:
    n0 = len(rig.sent)
    rig.rx(f.COB_SDO_RX + node_id, f.sdo_initiate_upload(index, sub))
    replies = [d for c, d in rig.sent[n0:] if c == f.COB_SDO_TX + node_id]
    assert len(replies) == 1, rig.sent[n0:]
    assert not [c for c, _ in rig.sent[n0:] if 0x580 < c < 0x600 and c != 0x580 + node_id]
    return int(struct.unpack_from("<I", replies[0], 4)[0])


def offline_counts(node: Node, records: list[StepRecord]) -> list[int]:
    """The node's offline plant stepped with the torques it applied: counts after each step."""
    plant: PlantPort = make_plant(node.cfg)
    plant.reset()
    d = SimulatedDrive(node.node_id, node.cfg, plant)     # its scaling (0x608F, 0x6091)
    out = []
    for r in records:
        m = plant.step(r.torque_cmd, DT)
        out.append(d.scaling.motor_rad_to_counts(m.motor_q))
    return out


def script(rig: Any, nodes: list[Node]) -> dict[str, Any]:
    """Boot, SDO per node, NMT, independent state walks, torque steps, broadcast stop/start."""
    ids = [n.node_id for n in nodes]
    out: dict[str, Any] = {}
    boot = [c for c, d in rig.sent if d == b"\x00"]
    out["boot"] = boot
    out["serial"] = [sdo_upload(rig, i, 0x1018, 4) for i in ids]
    out["status0"] = [sdo_upload(rig, i, 0x6041, 0) for i in ids]
    out["ratio"] = [sdo_upload(rig, i, 0x6091, 1) for i in ids]
    # NMT start of the first node only: only it answers a SYNC
    rig.rx(f.COB_NMT, f.encode_nmt(f.NmtCommand.START, ids[0]))
    n0 = len(rig.sent)
    rig.sync()
    out["only_first"] = sorted({c for c, _ in rig.sent[n0:] if 0x180 < c < 0x400})
    # NMT broadcast start: all answer
    rig.rx(f.COB_NMT, f.encode_nmt(f.NmtCommand.START, 0))
    n0 = len(rig.sent)
    rig.sync()
    out["all"] = sorted({c for c, _ in rig.sent[n0:] if 0x180 < c < 0x400})
    # independent walks along shutdown / switch on / enable: node k goes k + 1 steps, the
    # last node all three
    walk = (0x06, 0x07, 0x0F)
    torques = {i: 100 * (k + 1) * (-1) ** k for k, i in enumerate(ids)}      # per mille
    for step in range(3):
        for k, i in enumerate(ids):
            if step <= (k if i != ids[-1] else 2):
                rig.rx(0x200 + i, struct.pack("<Hh", walk[step], torques[i]))
        rig.sync()
    n0 = len(rig.sent)
    rig.sync()
    out["states"] = [tpdo1(rig, n0, i)[-1][0] & 0x6F for i in ids]      # statusword state bits
    # the last node is enabled and applies its torque; the others hold 0 or are not enabled
    for _ in range(200):
        for i in ids:
            rig.rx(0x200 + i, struct.pack("<Hh", 0x0F if i == ids[-1] else walk[0], torques[i]))
        rig.sync()
    n0 = len(rig.sent)
    # broadcast stop (nodes not enabled; the enabled one faults: left Operational)
    rig.rx(f.COB_NMT, f.encode_nmt(f.NmtCommand.STOP, 0))
    rig.sync()
    out["after_stop"] = sorted({c for c, _ in rig.sent[n0:] if 0x180 < c < 0x400})
    out["emcy_on_stop"] = [(c, f.decode_emcy(d).error_code) for c, d in rig.sent[n0:]
                           if 0x080 < c < 0x100]
    out["nmt"] = [d.nmt for d in rig.drives]
    rig.rx(f.COB_NMT, f.encode_nmt(f.NmtCommand.START, 0))
    n0 = len(rig.sent)
    rig.sync()
    out["after_restart"] = sorted({c for c, _ in rig.sent[n0:] if 0x180 < c < 0x400})
    return out


def _check(out: dict[str, Any], nodes: list[Node], rig: Any) -> None:
    ids = [n.node_id for n in nodes]
    assert out["boot"] == [0x700 + i for i in ids]
    assert out["serial"] == [n.cfg.serial for n in nodes]
    assert out["ratio"] == [n.cfg.gear_motor_revs for n in nodes]
    assert out["status0"] == [0x0240] * len(ids)                  # switch on disabled, remote
    assert out["only_first"] == [0x180 + ids[0], 0x280 + ids[0], 0x380 + ids[0]]
    assert out["all"] == sorted(c + i for c in (0x180, 0x280, 0x380) for i in ids)
    ready, switched_on, enabled = 0x21, 0x23, 0x27         # statusword & 0x6F (CiA 402)
    assert out["states"] == [ready, switched_on, enabled][:len(ids) - 1] + [enabled]
    assert out["after_stop"] == []
    assert out["emcy_on_stop"] == [(0x080 + ids[-1], f.EMCY_COMMUNICATION)]
    assert out["nmt"] == [f.NmtState.STOPPED] * len(ids)
    assert out["after_restart"] == sorted(c + i for c in (0x180, 0x280, 0x380) for i in ids)
    # each joint's own plant: the enabled node's counts equal its offline plant stepped
    # with the torques it applied; the torque is its own target (per mille of its rating)
    last = nodes[-1]
    recs = rig.records[last.node_id]
    applied = [r.torque_cmd for r in recs if r.state == "OPERATION_ENABLED"]
    k = len(ids) - 1
    target = 100 * (k + 1) * (-1) ** k * last.cfg.rated_torque_mNm / 1e6       # N*m
    assert applied and all(t == pytest.approx(target, rel=1e-12) for t in applied)
    offline = offline_counts(last, recs)
    assert offline[-1] != 0
    assert [r.position_counts for r in recs[1:]] == offline[:-1]
    for n in nodes:                                 # every node: log = its offline plant
        rs = rig.records[n.node_id]
        assert [r.position_counts for r in rs[1:]] == offline_counts(n, rs)[:-1]


def _run(make_rig: Any, nodes: list[Node]) -> tuple[dict[str, Any], Any]:
    rig = make_rig(nodes)
    try:
        out = script(rig, nodes)
    finally:
        rig.close()
    return out, rig


@pytest.mark.parametrize("which", ["robot-bus0", "three"])
def test_c_group_nodes_boot_sdo_walk_sync_and_plants(which: str, tmp_path: Path) -> None:
    nodes = robot_bus(0) if which == "robot-bus0" else three_nodes(tmp_path)
    out, rig = _run(CGroupRig, fresh(nodes))
    _check(out, nodes, rig)


@pytest.mark.parametrize("which", ["robot-bus0", "three"])
def test_python_nodes_side_by_side_equal_the_c_group(which: str, tmp_path: Path) -> None:
    nodes = robot_bus(0) if which == "robot-bus0" else three_nodes(tmp_path)
    py_out, py = _run(PyRig, fresh(nodes))
    _check(py_out, nodes, py)
    c_out, c = _run(CGroupRig, fresh(nodes))
    assert c_out == py_out
    assert c.records == py.records                       # every node's step log, bit for bit
    tp = [x for x in py.sent if 0x180 < x[0] < 0x400]
    assert [x for x in c.sent if 0x180 < x[0] < 0x400] == tp   # TPDOs, in order


def test_c_group_answers_a_sync_with_every_tpdo_before_any_plant_step(tmp_path: Path) -> None:
    """One SYNC: the TPDOs of all nodes (state at k dt), grouped before anything else."""
    nodes = fresh(three_nodes(tmp_path))
    rig = CGroupRig(nodes)
    try:
        rig.rx(f.COB_NMT, f.encode_nmt(f.NmtCommand.START, 0))
        n0 = len(rig.sent)
        rig.sync()
        cobs = [c for c, _ in rig.sent[n0:]]
        assert cobs == [c + n.node_id for n in nodes for c in (0x180, 0x280, 0x380)]
        g = rig.group.g
        assert g.syncs == 1 and g.last_tpdo_ns >= g.last_sync_ns > 0
    finally:
        rig.close()


def test_group_refuses_duplicate_node_and_second_reader() -> None:
    from servo_rt.core.ffi import lib
    from servo_rt.drive.ccycle import DriveCycle, DriveCycleGroup
    from servo_rt.drive.plant_port import RigidInertia

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        c1 = DriveCycle(b.fileno(), 1, RigidInertia())
        c2 = DriveCycle(b.fileno(), 1, RigidInertia())
        with pytest.raises(Exception, match="srt_dcg_add"):
            DriveCycleGroup([c1, c2])
        c3 = DriveCycle(b.fileno(), 2, RigidInertia())
        c4 = DriveCycle(b.fileno(), 3, RigidInertia())
        DriveCycleGroup([c3, c4])
        assert lib.srt_dc_service(c3.dc, 0) == lib.SRT_E_STATE    # the group reads the fd
        assert lib.srt_dc_start(c3.dc, 0) == lib.SRT_E_STATE
        for c in (c1, c2, c3, c4):
            c.close()
    finally:
        a.close()
        b.close()


def test_python_path_on_the_virtual_bus(tmp_path: Path) -> None:
    """run_drives (what serve_nodes runs without a socket) on python-can's virtual bus."""
    can = pytest.importorskip("can")
    channel = f"multinode-{uuid.uuid4().hex}"
    nodes = fresh(three_nodes(tmp_path))
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    drives = [SimulatedDrive(n.node_id, n.cfg, n.plant) for n in nodes]
    stop, ready = threading.Event(), threading.Event()
    th = threading.Thread(target=run_drives, args=(drive_bus, drives, stop, ready), daemon=True)
    th.start()
    try:
        assert ready.wait(5)

        def collect(want: set[int], timeout: float = 5.0) -> set[int]:
            seen: set[int] = set()
            t0 = time.monotonic()
            while not want <= seen and time.monotonic() - t0 < timeout:
                m = master.recv(0.1)
                if m is not None:
                    seen.add(m.arbitration_id)
            return seen

        ids = [n.node_id for n in nodes]
        assert {0x700 + i for i in ids} <= collect({0x700 + i for i in ids})
        master.send(can.Message(arbitration_id=0, is_extended_id=False,
                                data=f.encode_nmt(f.NmtCommand.START, 0)))
        time.sleep(0.05)
        master.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b""))
        want = {c + i for c in (0x180, 0x280, 0x380) for i in ids}
        assert want <= collect(want)
        assert [d.nmt for d in drives] == [f.NmtState.OPERATIONAL] * 3
        assert [d.stats.syncs for d in drives] == [1, 1, 1]
    finally:
        stop.set()
        th.join(5)
        drive_bus.shutdown()
        master.shutdown()


# ---------------------------------------------------------------------------- configuration
def test_robot6_file_three_buses_of_two() -> None:
    pytest.importorskip("servo_rt.plant")
    pf = PlantFile.load(ROBOT)
    assert pf.multi and pf.buses == (0, 1, 2)
    assert [(n.name, n.node_id, n.bus) for n in pf.nodes] == [
        ("base", 1, 0), ("shoulder", 2, 0), ("elbow", 3, 1), ("wrist1", 4, 1),
        ("wrist2", 5, 2), ("wrist3", 6, 2)]
    nodes = make_node_plants(pf)
    params = [n.plant.plant.params for n in nodes]               # type: ignore[attr-defined]
    assert [p.N for p in params] == [n.cfg.gear_motor_revs for n in nodes]
    assert all(50 <= p.N <= 160 for p in params)
    assert [p.mgl > 0 for p in params] == [False, True, True, False, False, False]
    # shoulder/elbow drives larger than the wrist's
    assert params[1].K1 > params[2].K1 > params[3].K1 > params[4].K1
    assert params[1].J_l > params[3].J_l
    assert all(p.enc_counts == n.cfg.encoder_counts for p, n in zip(params, nodes))
    with pytest.raises(InputError, match="choose one with --bus"):
        pf.on_bus(None)


def test_single_node_file_unchanged() -> None:
    from servo_rt.drive.config import DriveConfig, example_plant_config_path

    pf = PlantFile.load(example_plant_config_path(), node_id=5)
    assert not pf.multi and len(pf.nodes) == 1
    assert pf.nodes[0].node_id == 5 and pf.nodes[0].drive == DriveConfig.load(
        example_plant_config_path())
    assert pf.on_bus(None) == pf.on_bus(0) == pf.nodes
    assert PlantFile.load(example_plant_config_path()).nodes[0].node_id == 1


def _err(tmp_path: Path, text: str, name: str = "robot6-plant.toml", bus: int | None = None,
         node_id: int | None = None) -> str:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        pf = PlantFile.load(p, node_id)
        make_node_plants(pf, pf.on_bus(bus))
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(p) + ": "), msg
    return msg[len(str(p)) + 2:]


NODE = '[[nodes]]\nnode_id = {id}\nname = "{name}"\nbus = {bus}\n'


def test_config_errors_name_file_and_table(tmp_path: Path) -> None:
    pytest.importorskip("servo_rt.plant")
    hd = '[plant]\nmodel = "hd_arm"\n'
    three = "".join(NODE.format(id=i + 1, name=f"j{i}", bus=0) for i in range(3))
    # duplicate node-ID on one bus (the same ID on another bus is fine)
    assert _err(tmp_path, NODE.format(id=1, name="a", bus=0) + NODE.format(id=1, name="b", bus=0)
                ) == "nodes[1].node_id: 1 is already the node-ID of nodes[0] on bus 0 " \
                     "(unique per bus)"
    ok = tmp_path / "ok.toml"
    ok.write_text(NODE.format(id=1, name="a", bus=0) + NODE.format(id=1, name="b", bus=1))
    assert [n.bus for n in PlantFile.load(ok).nodes] == [0, 1]
    # unknown key with the suggestion, in the node's plant / drive / own table
    msg = _err(tmp_path, hd + three + "[nodes.plant]\nK11 = 5000.0\n")
    assert msg.startswith("nodes[2].plant.K11: unknown key; did you mean 'K1'?"), msg
    msg = _err(tmp_path, hd + three + "[nodes.plant.params]\nJ_ll = 0.1\n")
    assert msg.startswith("nodes[2].plant.J_ll: unknown key; did you mean 'J_l'?"), msg
    msg = _err(tmp_path, three + "[nodes.drive]\nencoder_count = 4096\n")
    assert msg.startswith("nodes[2].drive.encoder_count: unknown key; did you mean "
                          "'encoder_counts'?"), msg
    msg = _err(tmp_path, NODE.format(id=1, name="a", bus=0) + "busses = 1\n")
    assert msg.startswith("nodes[0].busses: unknown key; did you mean 'bus'?"), msg
    msg = _err(tmp_path, "[drivee]\n" + three)
    assert msg.startswith("drivee: unknown key; did you mean 'drive'?"), msg
    # a bad value names the node
    msg = _err(tmp_path, hd + three + "[nodes.plant]\nK1 = -1.0\n")
    assert msg.startswith("nodes[2]: plant parameter hd_arm.K1"), msg
    msg = _err(tmp_path, three + "[nodes.drive]\nperiod_us = 1\n")
    assert msg == "nodes[2].drive.period_us: 1 outside 50..100000"
    # missing tables / keys
    assert _err(tmp_path, NODE.format(id=1, name="a", bus=0) + NODE.format(id=2, name="b", bus=1),
                bus=5) == "--bus 5: no [[nodes]] table with bus = 5 (buses here: 0, 1)"
    assert _err(tmp_path, "nodes = 3\n") == "nodes: must be one or more [[nodes]] tables"
    assert _err(tmp_path, '[[nodes]]\nname = "a"\n').startswith("nodes[0]: missing key 'node_id'")
    assert _err(tmp_path, NODE.format(id=1, name="a", bus=0) + "drive = 3\n") == \
        "[nodes[0].drive] must be a table, got 3"
    assert _err(tmp_path, NODE.format(id=1, name="a", bus=0) + NODE.format(id=2, name="a", bus=0)
                ) == "nodes[1].name: 'a' is already the name of nodes[0]"
    assert _err(tmp_path, NODE.format(id=1, name="a", bus=0), node_id=3).startswith(
        "--node-id: the node-IDs of a [[nodes]] file come from")
    # the shared [plant] is checked on its own first, under its own name
    msg = _err(tmp_path, '[plant]\nmodel = "hd_arm"\nK11 = 1.0\n' + three)
    assert msg.startswith("plant.K11: unknown key; did you mean 'K1'?"), msg


def test_cli_checks_the_file_before_the_bus(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from servo_rt.cli.main import main

    p = tmp_path / "bad.toml"
    p.write_text(NODE.format(id=1, name="a", bus=0) + NODE.format(id=1, name="b", bus=0))
    assert main(["plant", "--config", str(p), "--interface", "virtual"]) != 0
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{p}: nodes[1].node_id: 1 is already" in err, err
    assert main(["plant", "--config", str(ROBOT), "--interface", "virtual"]) != 0
    assert "choose one with --bus" in capsys.readouterr().err


# ---------------------------------------------------------------------------- namespace
def _netns() -> tuple[bool, str]:
    hil = Path(__file__).resolve().parents[2] / "hil"
    if str(hil) not in sys.path:
        sys.path.insert(0, str(hil))
    from netns import netns_available

    ok, why = netns_available()
    return bool(ok), str(why)


_NS_OK, _NS_WHY = _netns()


@pytest.mark.netns
@pytest.mark.skipif(not _NS_OK, reason=_NS_WHY)
def test_plant_bus1_of_robot6_in_a_namespace(tmp_path: Path) -> None:
    """``servo-rt plant --config robot6-plant.toml --bus 1`` over udp_multicast in a private
    namespace made here: boot-up, SDO and SYNC answers of both nodes (elbow 3, wrist1 4)."""
    import subprocess

    import can
    from netns import UDP_MULTICAST_CHANNEL, NetNamespace

    from servo_rt.drive.process import read_step_log

    exe = str(Path(sys.executable).parent / "servo-rt")
    log = tmp_path / "bus1.csv"
    ids = (3, 4)
    with NetNamespace() as ns:
        with ns.inside():
            bus = can.Bus(interface="udp_multicast", channel=UDP_MULTICAST_CHANNEL, fd=False)
        try:
            plant = ns.popen([exe, "plant", "--config", str(ROBOT), "--bus", "1",
                              "--interface", "udp_multicast", "--channel",
                              UDP_MULTICAST_CHANNEL, "--log", str(log), "-v"],
                             stderr=subprocess.PIPE, text=True)

            def collect(want: set[int], timeout: float) -> dict[int, bytes]:
                seen: dict[int, bytes] = {}
                t0 = time.monotonic()
                while not want <= set(seen) and time.monotonic() - t0 < timeout:
                    m = bus.recv(0.1)
                    if m is not None and m.arbitration_id in want:
                        seen[m.arbitration_id] = bytes(m.data)
                return seen

            assert set(collect({0x703, 0x704}, 20.0)) == {0x703, 0x704}      # boot-ups
            for i in ids:
                bus.send(can.Message(arbitration_id=0x600 + i, is_extended_id=False,
                                     data=f.sdo_initiate_upload(0x6091, 1)))
            sdo = collect({0x583, 0x584}, 5.0)
            assert {c: struct.unpack_from("<I", d, 4)[0] for c, d in sdo.items()} == \
                {0x583: 120, 0x584: 100}                                    # gear ratios
            bus.send(can.Message(arbitration_id=0, is_extended_id=False,
                                 data=f.encode_nmt(f.NmtCommand.START, 0)))
            time.sleep(0.05)
            want = {c + i for c in (0x180, 0x280, 0x380) for i in ids}
            answered = 0
            for _ in range(50):
                bus.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))
                answered += set(collect(want, 0.2)) == want
            assert answered == 50
            ns.stop(plant)
            err = plant.stderr.read() if plant.stderr else ""
            assert "cyclic path in C (one thread for all nodes)" in err, err
        finally:
            bus.shutdown()
    for name in ("elbow", "wrist1"):
        rows = read_step_log(tmp_path / f"bus1.{name}.csv")
        assert len(rows) == 50 and [r["k"] for r in rows] == list(range(50))
