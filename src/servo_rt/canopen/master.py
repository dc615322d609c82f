"""CANopen master subset for servo-rt.

Two phases on one python-can bus:

* **configuration** (after :meth:`Master.open`): a ``can.Notifier`` thread feeds received
  frames to the dispatcher; SDO (expedited and segmented) goes through the ``canopen``
  library's SDO client with our EDS; NMT, heartbeat and EMCY are ours.
* **cyclic** (:meth:`Master.start_cyclic`): the notifier is stopped and the loop thread reads
  the bus itself in :meth:`CyclicExchange.wait` -- no thread switch, no canopen callback in
  the cyclic path (``bench/test_can_roundtrip.py`` measures why). SYNC and RPDO frames are
  pre-built ``can.Message`` objects refilled with ``struct.pack_into``. Frames that are not
  TPDOs are dispatched as in the configuration phase, so SDO keeps working from another
  thread.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass
from importlib.resources import files
from typing import Self

import can
import canopen
from canopen.sdo.exceptions import SdoError

from servo_rt.bus.load import BusLoad, CyclicFrame, check_bus_load
from servo_rt.canopen import frames as f
from servo_rt.canopen.consumers import EmcyConsumer, HeartbeatConsumer
from servo_rt.canopen.od import STRUCT_FORMAT, DataType
from servo_rt.canopen.pdo import COB_ID_INVALID, mapping_entry, pdo_cob_id
from servo_rt.cia402 import objects as o

log = logging.getLogger("servo_rt.canopen")

EDS_PATH = str(files("servo_rt.data") / "servo_rt_drive.eds")

# Objects the master knows how to map, their type and the Feedback attribute they fill.
MAPPABLE: dict[tuple[int, int], tuple[DataType, str]] = {
    (o.STATUSWORD, 0): (DataType.UNSIGNED16, "statusword"),
    (o.POSITION_ACTUAL, 0): (DataType.INTEGER32, "position"),
    (o.VELOCITY_ACTUAL, 0): (DataType.INTEGER32, "velocity"),
    (o.TORQUE_ACTUAL, 0): (DataType.INTEGER16, "torque"),
    (o.LINK_STATE, 1): (DataType.REAL32, "link_q"),
    (o.LINK_STATE, 2): (DataType.REAL32, "link_acc"),
    (o.ERROR_CODE, 0): (DataType.UNSIGNED16, "error_code"),
    (o.MODES_DISPLAY, 0): (DataType.INTEGER8, "mode"),
    (o.CONTROLWORD, 0): (DataType.UNSIGNED16, "controlword"),
    (o.TARGET_TORQUE, 0): (DataType.INTEGER16, "target_torque"),
    (o.TARGET_POSITION, 0): (DataType.INTEGER32, "target_position"),
    (o.TORQUE_OFFSET, 0): (DataType.INTEGER16, "torque_offset"),
    (o.VELOCITY_OFFSET, 0): (DataType.INTEGER32, "velocity_offset"),
    (o.TARGET_VELOCITY, 0): (DataType.INTEGER32, "target_velocity"),
    (o.IP_DATA, 1): (DataType.INTEGER32, "ip_position"),
    (o.MODES_OF_OPERATION, 0): (DataType.INTEGER8, "mode_command"),
}


@dataclass(frozen=True)
class PdoSpec:
    """One PDO: its objects in frame order and their data types (default: MAPPABLE's)."""

    objects: tuple[tuple[int, int], ...]
    every: int = 1           # transmission type: TPDO 1..240 (every n-th SYNC); RPDO 1 (or
                             # 0..240, 254, 255 as configured)
    types: tuple[DataType, ...] = ()
    cob_id: int | None = None    # None: the predefined connection set

    def __post_init__(self) -> None:
        if not self.types:
            object.__setattr__(self, "types", tuple(MAPPABLE[x][0] for x in self.objects))

    @property
    def fmt(self) -> str:
        return "<" + "".join(STRUCT_FORMAT[t] for t in self.types)

    @property
    def size(self) -> int:
        return struct.calcsize(self.fmt)

    @property
    def names(self) -> tuple[str, ...]:
        """What each object is to servo-rt (MAPPABLE's names; "" for one it only maps)."""
        return tuple(MAPPABLE[x][1] if x in MAPPABLE else "" for x in self.objects)

    def cob(self, kind: str, number: int, node_id: int) -> int:
        return self.cob_id if self.cob_id is not None else pdo_cob_id(kind, number, node_id)


@dataclass(frozen=True)
class PdoPlan:
    """The cyclic traffic of one drive: its TPDOs and RPDOs (1-based PDO numbers by position)."""
    tpdos: tuple[PdoSpec, ...]
    rpdos: tuple[PdoSpec, ...]

    def frames(self, sync_counter: bool) -> list[CyclicFrame]:
        out = [CyclicFrame("SYNC", 1 if sync_counter else 0)]
        out += [CyclicFrame(f"TPDO{i}", p.size, p.every) for i, p in enumerate(self.tpdos, 1)]
        out += [CyclicFrame(f"RPDO{i}", p.size, 1) for i, p in enumerate(self.rpdos, 1)]
        return out


def default_plan(mode: int = o.Mode.CST, link_every: int = 1) -> PdoPlan:
    """The drive's default mapping: TPDO1 statusword + position, TPDO2 velocity + torque,
    TPDO3 link position + tip acceleration (every ``link_every`` SYNCs, 0: not sent);
    RPDO1 controlword + target torque (CST) or RPDO1 controlword + torque offset and
    RPDO2 target position (CSP)."""
    tpdos: list[PdoSpec] = [PdoSpec(((o.STATUSWORD, 0), (o.POSITION_ACTUAL, 0))),
             PdoSpec(((o.VELOCITY_ACTUAL, 0), (o.TORQUE_ACTUAL, 0)))]
    if link_every:
        tpdos.append(PdoSpec(((o.LINK_STATE, 1), (o.LINK_STATE, 2)), link_every))
    if mode == o.Mode.CSP:
        rpdos = [PdoSpec(((o.CONTROLWORD, 0), (o.TORQUE_OFFSET, 0))),
                 PdoSpec(((o.TARGET_POSITION, 0),))]
    else:
        rpdos = [PdoSpec(((o.CONTROLWORD, 0), (o.TARGET_TORQUE, 0)))]
    return PdoPlan(tuple(tpdos), tuple(rpdos))


@dataclass
class Feedback:
    """Latest TPDO values of one drive, updated in place (CiA 402 units: counts, per mille)."""
    statusword: int = 0
    position: int = 0            # counts, motor side
    velocity: int = 0            # counts/s, motor side
    torque: int = 0              # per mille of rated torque
    link_q: float = math.nan     # rad, link side
    link_acc: float = math.nan   # m/s^2, link tip
    error_code: int = 0
    mode: int = 0
    received: int = 0            # bit i: TPDO i+1 arrived since the last SYNC
    stamp: float = 0.0           # receive time of the last TPDO (monotonic s)


@dataclass
class ExchangeStats:
    cycles: int = 0
    complete: int = 0            # cycles in which every expected TPDO arrived
    incomplete: int = 0
    late_tpdos: int = 0          # TPDOs that arrived after their cycle was over
    other_frames: int = 0


class CyclicExchange:
    """SYNC -> TPDOs -> RPDO for one drive, without the canopen library in the path."""

    def __init__(self, master: Master, plan: PdoPlan, sync_overflow: int = 0) -> None:
        self.master = master
        self.bus = master.bus
        node = master.node_id
        self.feedback = Feedback()
        self.stats = ExchangeStats()
        # SYNC frames, one per counter value.
        if sync_overflow >= 2:
            self._syncs = [can.Message(arbitration_id=f.COB_SYNC, data=f.encode_sync(c),
                                       is_extended_id=False) for c in range(1, sync_overflow + 1)]
        else:
            self._syncs = [can.Message(arbitration_id=f.COB_SYNC, data=b"", is_extended_id=False)]
        self._sync_i = 0
        self._tpdo: dict[int, tuple[int, struct.Struct, tuple[str, ...]]] = {}
        self._expected = 0
        self._every = []
        for i, spec in enumerate(plan.tpdos):
            self._tpdo[spec.cob("tpdo", i + 1, node)] = (1 << i, struct.Struct(spec.fmt),
                                                         spec.names)
            self._every.append(spec.every)
        self._rpdo_msgs: list[can.Message] = []
        self._rpdo_structs: list[struct.Struct] = []
        for i, spec in enumerate(plan.rpdos):
            st = struct.Struct(spec.fmt)
            self._rpdo_structs.append(st)
            self._rpdo_msgs.append(can.Message(arbitration_id=spec.cob("rpdo", i + 1, node),
                                               data=bytearray(st.size), is_extended_id=False))
        self._k = 0

    def send_sync(self) -> None:
        """Start a cycle: TPDOs still queued from the last one are read first (and counted
        late), then the SYNC goes out."""
        self._drain()
        fb = self.feedback
        fb.received = 0
        self._expected = sum(1 << i for i, n in enumerate(self._every) if self._k % n == 0)
        self._k += 1
        msg = self._syncs[self._sync_i]
        self._sync_i = (self._sync_i + 1) % len(self._syncs)
        self.bus.send(msg)

    def poll(self, deadline: float | None = None) -> int:
        """Read every frame received since the last call, without waiting; returns the bitmask
        of TPDOs among them (bit i: TPDO i+1) and clears it.

        For the no-wait cycle of a servo loop: poll (TPDOs of the previous SYNC), compute,
        :meth:`send_rpdo`, then :meth:`sync`. The drive applies the RPDO at that SYNC and
        answers with its TPDOs, which the next poll reads: one period of transport delay,
        whatever the scheduling of either process within the period. With ``deadline``
        (time.monotonic s), a TPDO1 not yet in is waited for until then.
        """
        recv, tpdo, fb = self._recv, self._tpdo, self.feedback
        clock = time.monotonic
        while True:
            timeout = 0.0
            if deadline is not None and not fb.received & 1:
                timeout = max(0.0, deadline - clock())
            msg = recv(timeout)
            if msg is None:
                if timeout == 0.0:
                    break
                continue
            if msg.arbitration_id in tpdo:
                self._take(msg)
            else:
                self.stats.other_frames += 1
                self.master.dispatch(msg)
        got = self.feedback.received
        self.feedback.received = 0
        self.stats.cycles += 1
        if got & 1:
            self.stats.complete += 1
        else:
            self.stats.incomplete += 1
        return got

    @property
    def sync_index(self) -> int:
        """Where the SYNC counter sequence stands (the next SYNC sent is the one after it)."""
        return self._sync_i

    @sync_index.setter
    def sync_index(self, index: int) -> None:
        self._sync_i = index % len(self._syncs)

    def sync(self) -> None:
        """Send the next SYNC (with its counter) without reading anything first."""
        msg = self._syncs[self._sync_i]
        self._sync_i = (self._sync_i + 1) % len(self._syncs)
        self._k += 1
        self.bus.send(msg)

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except can.CanOperationError:       # undecodable frame: counted and dropped
            self.master.dropped += 1
            return None

    def _drain(self) -> None:
        recv = self._recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            if msg.arbitration_id in self._tpdo:
                self.stats.late_tpdos += 1
                self._take(msg)
            else:
                self.stats.other_frames += 1
                self.master.dispatch(msg)

    def _take(self, msg: can.Message) -> None:
        bit, st, names = self._tpdo[msg.arbitration_id]
        data = msg.data
        if len(data) < st.size:
            self.master.dropped += 1
            return
        fb = self.feedback
        for name, value in zip(names, st.unpack_from(data)):
            if name:
                setattr(fb, name, value)
        fb.received |= bit
        fb.stamp = msg.timestamp

    def wait(self, deadline: float) -> bool:
        """Read frames until every TPDO of this cycle arrived or ``deadline`` (time.monotonic
        s) passed. True if complete; else :attr:`feedback` holds older values for the rest."""
        recv, tpdo, fb = self._recv, self._tpdo, self.feedback
        clock = time.monotonic
        self.stats.cycles += 1
        while fb.received & self._expected != self._expected:
            remaining = deadline - clock()
            if remaining <= 0:
                self.stats.incomplete += 1
                return False
            msg = recv(remaining)
            if msg is None:
                continue
            if msg.arbitration_id in tpdo:
                self._take(msg)
            else:
                self.stats.other_frames += 1
                self.master.dispatch(msg)
        self.stats.complete += 1
        return True

    def send_rpdo(self, number: int, *values: int) -> None:
        """RPDO ``number`` (1-based) with the values of its mapping, in order."""
        msg = self._rpdo_msgs[number - 1]
        self._rpdo_structs[number - 1].pack_into(msg.data, 0, *values)
        self.bus.send(msg)


class MasterError(RuntimeError):
    """A drive did not do what boot asked (one line: node, object, why)."""


class SdoAbortError(MasterError):
    """The drive answered an SDO request with an abort code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


class Master:
    """CANopen master for one drive (node) on a python-can bus."""

    def __init__(self, bus: can.BusABC, node_id: int, eds: str = EDS_PATH,
                 heartbeat_timeout: float = 0.3) -> None:
        f.check_node_id(node_id)
        self.bus = bus
        self.node_id = node_id
        self.network = canopen.Network(bus)
        self.node = self.network.add_node(node_id, eds)
        self.heartbeat = HeartbeatConsumer(heartbeat_timeout)
        self.heartbeat.watch(node_id)
        self.emcy = EmcyConsumer()
        self.dropped = 0
        self._notifier: can.Notifier | None = None
        self._bootup = threading.Event()
        self.heartbeat.on_bootup = lambda nid: self._bootup.set() if nid == node_id else None
        self.cyclic: CyclicExchange | None = None
        self.bus_load: BusLoad | None = None

    # --------------------------------------------------------------- plumbing
    def dispatch(self, msg: can.Message) -> None:
        """Any received frame that is not a cyclic TPDO."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cob = msg.arbitration_id
        fn, nid = cob & 0x780, cob & 0x7F
        now = time.monotonic()
        data = bytes(msg.data)
        if fn == f.COB_HEARTBEAT and nid:
            self.heartbeat.on_frame(nid, data, now)
        elif fn == f.COB_EMCY and nid:
            self.emcy.on_frame(nid, data, now)
        elif fn == f.COB_SDO_TX and nid:
            self.network.notify(cob, bytearray(data), msg.timestamp)

    class _Listener(can.Listener):
        #: errors in a row, no frame between, after which the bus is taken for broken
        MAX_ERRORS_IN_A_ROW = 10_000

        def __init__(self, master: Master) -> None:
            self.master = master
            self.errors_in_a_row = 0

        def on_message_received(self, msg: can.Message) -> None:
            self.errors_in_a_row = 0
            self.master.dispatch(msg)

        def on_error(self, exc: Exception) -> None:
            """A frame python-can could not decode (udp_multicast): count it, keep going.
            Other errors are not handled here (python-can then ends the receive thread). On
            a bus shut down under the master, or one that gives nothing but errors, every
            recv raises at once: the receive thread ends, quietly (kept going, it spun a
            CPU for the rest of the process)."""
            bus = self.master.bus
            if not isinstance(exc, can.CanOperationError):
                raise NotImplementedError
            self.errors_in_a_row += 1
            closed = bool(getattr(bus, "_is_shutdown", False))
            if closed or self.errors_in_a_row > self.MAX_ERRORS_IN_A_ROW:
                if not closed:
                    log.error("node %d: %d receive errors in a row on %s, the last: %s; the "
                              "master stops receiving", self.master.node_id,
                              self.errors_in_a_row, bus.channel_info, exc)
                notifier = self.master._notifier
                if notifier is not None:
                    notifier._stopped = True     # its loop's flag (stop() joins this thread)
                return
            self.master.dropped += 1

    def open(self) -> Master:
        """Start the configuration phase (a receive thread)."""
        if self._notifier is None:
            self._notifier = can.Notifier(self.bus, [Master._Listener(self)], timeout=0.05)
        return self

    def close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- NMT
    def nmt(self, command: f.NmtCommand, node_id: int | None = None) -> None:
        nid = self.node_id if node_id is None else node_id
        self.bus.send(can.Message(arbitration_id=f.COB_NMT, data=f.encode_nmt(command, nid),
                                  is_extended_id=False))

    def reset_and_wait_bootup(self, timeout: float = 2.0, retries: int = 3) -> None:
        """NMT reset node, then wait for the boot-up message; resent (UDP may drop it) after
        ``timeout / retries`` s, each wait twice the last, within ``timeout`` s in all.

        A drive slower to boot than one wait answers every reset it received with a reboot:
        after a resend the first boot-up may answer an earlier reset, and a later one would
        reset the drive again while it is being configured (its set-up lost). So after a
        resend this waits until no further boot-up comes for 1.5 times the interval between
        the last two resets."""
        wait = timeout / max(1, retries)
        end = time.monotonic() + timeout
        sent, gap = 0, 0.0                  # resets sent, s between the last two
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise MasterError(f"node {self.node_id}: no boot-up within {timeout} s "
                                  f"({sent} NMT reset{'s' if sent != 1 else ''} sent)")
            self._bootup.clear()
            self.nmt(f.NmtCommand.RESET_NODE)
            sent += 1
            t = min(wait, left)
            if self._bootup.wait(t):
                break
            gap, wait = t, 2 * wait
        for _ in range(sent - 1):           # at most one boot-up per reset still in flight
            self._bootup.clear()
            if not self._bootup.wait(1.5 * gap):
                return

    # --------------------------------------------------------------- SDO
    def sdo_read(self, index: int, sub: int = 0) -> bytes:
        return self._retry(lambda: self.node.sdo.upload(index, sub))

    def sdo_write(self, index: int, sub: int, data: bytes) -> None:
        self._retry(lambda: self.node.sdo.download(index, sub, data))

    def label(self, index: int, sub: int = 0) -> str:
        """``0x6071:0 Target torque``: the object as the EDS names it."""
        var = self.node.object_dictionary.get_variable(index, sub)
        name = f" {var.name}" if var is not None else ""
        return f"0x{index:04X}:{sub}{name}"

    def _sdo_error(self, exc: Exception, index: int, sub: int, what: str) -> MasterError:
        """One line: the node, the object, the abort code and its meaning (or the timeout)."""
        where = f"node {self.node_id}: {self.label(index, sub)}"
        if isinstance(exc, canopen.SdoAbortedError):
            meaning = canopen.SdoAbortedError.CODES.get(exc.code, "abort code not in CiA 301")
            return SdoAbortError(f"{where}: SDO abort 0x{exc.code:08X} ({meaning}) {what}",
                                 exc.code)
        return MasterError(f"{where}: no answer {what} (SDO timeout: {exc})")

    def read(self, index: int, sub: int = 0) -> int | float | str:
        """Typed read by the EDS' data type. SDO aborts and timeouts raise MasterError with
        one line naming the node and the object."""
        var = self.node.object_dictionary.get_variable(index, sub)
        if var is None:
            raise MasterError(f"node {self.node_id}: 0x{index:04X}:{sub} is not in the EDS")
        try:
            value = var.decode_raw(self.sdo_read(index, sub))
        except SdoError as exc:
            raise self._sdo_error(exc, index, sub, "reading it") from None
        if isinstance(value, (bytes, bytearray)):
            raise MasterError(f"node {self.node_id}: {self.label(index, sub)} is a domain, "
                              f"not a value")
        return value  # type: ignore[no-any-return]

    def write(self, index: int, sub: int, value: float | str) -> None:
        var = self.node.object_dictionary.get_variable(index, sub)
        if var is None:
            raise MasterError(f"node {self.node_id}: 0x{index:04X}:{sub} is not in the EDS")
        try:
            self.sdo_write(index, sub, var.encode_raw(value))
        except SdoError as exc:
            raise self._sdo_error(exc, index, sub, f"writing {value!r}") from None

    @staticmethod
    def _retry(fn, attempts: int = 3):  # type: ignore[no-untyped-def]
        """A lost frame (UDP) gives an SDO timeout: try again; aborts are final."""
        for i in range(attempts):
            try:
                return fn()
            except canopen.SdoCommunicationError:
                if i == attempts - 1:
                    raise

    # --------------------------------------------------------------- PDO set-up
    def configure_pdos(self, plan: PdoPlan, period: float, bitrate: int,
                       sync_overflow: int = 0, max_load: float = 1.0) -> CyclicExchange:
        """Check the bus load, then map the PDOs by SDO (CiA 301 procedure: invalidate,
        clear the count, write the entries, set the count, validate) and build the
        cyclic exchange. Unused PDOs of the drive are invalidated."""
        self.bus_load = check_bus_load(plan.frames(sync_overflow >= 2), bitrate, period, max_load)
        od = self.node.object_dictionary
        counts = {kind: sum(1 for i in range(512) if base + i in od)
                  for kind, base in (("rpdo", 0x1400), ("tpdo", 0x1800))}
        if len(plan.tpdos) > counts["tpdo"] or len(plan.rpdos) > counts["rpdo"]:
            raise MasterError(f"the plan needs {len(plan.tpdos)} TPDOs and {len(plan.rpdos)} "
                              f"RPDOs; the EDS has {counts['tpdo']} and {counts['rpdo']}")
        for kind, specs in (("tpdo", plan.tpdos), ("rpdo", plan.rpdos)):
            comm0, map0 = (0x1800, 0x1A00) if kind == "tpdo" else (0x1400, 0x1600)
            for i in range(counts[kind]):
                spec = specs[i] if i < len(specs) else None
                cob = spec.cob(kind, i + 1, self.node_id) if spec else self._default_cob(comm0 + i)
                self.write(comm0 + i, 1, cob | COB_ID_INVALID)
                if spec is None:
                    continue
                self.write(map0 + i, 0, 0)
                for s, ((index, sub), dtype) in enumerate(zip(spec.objects, spec.types), 1):
                    bits = 8 * struct.calcsize("<" + STRUCT_FORMAT[dtype])
                    self.write(map0 + i, s, mapping_entry(index, sub, bits))
                self.write(map0 + i, 0, len(spec.objects))
                self.write(comm0 + i, 2, spec.every)
                self.write(comm0 + i, 1, cob)
        if o.COMM_CYCLE_PERIOD in od:
            self.write(o.COMM_CYCLE_PERIOD, 0, round(period * 1e6))
        if o.SYNC_OVERFLOW in od:       # without it the caller sends SYNC without a counter
            self.write(o.SYNC_OVERFLOW, 0, sync_overflow)
        self.cyclic = CyclicExchange(self, plan, sync_overflow)
        return self.cyclic

    def _default_cob(self, comm: int) -> int:
        """The EDS' default COB-ID of a PDO (its 11 bits), to invalidate it."""
        var = self.node.object_dictionary.get_variable(comm, 1)
        return int(var.default or 0) & 0x7FF if var is not None else 0

    def start_cyclic(self) -> CyclicExchange:
        """Hand the bus to the calling (loop) thread."""
        if self.cyclic is None:
            raise MasterError("configure_pdos() first")
        self.close()
        return self.cyclic

    def stop_cyclic(self) -> None:
        self.open()

    def check_heartbeat(self, now: float | None = None) -> list[int]:
        return self.heartbeat.check(time.monotonic() if now is None else now)

