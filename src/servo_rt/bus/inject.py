"""The bus fault injector: a bridge between two udp_multicast buses that forwards every frame
both ways and, on a :class:`~servo_rt.bus.schedule.Schedule`, drops, delays, duplicates,
reorders, corrupts and injects frames.

The daemon sits on one bus (the *daemon side*), the simulated drive on the other (the
*drive side*); "down" is daemon -> drive, "up" is drive -> daemon. The bridge works on
python-can's datagrams (one msgpack map per frame, see csrc/udpmc_cdef.h) with plain UDP
sockets: it forwards the bytes as received and decodes only the COB-ID and data it needs to
match; a frame it changes is packed again with the same keys.

A bus's receive socket also gets every datagram sent to its port, its own included
(multicast loops back). The bridge sends from one unbound socket, so its own frames are the
ones whose source port is that socket's: they are not forwarded again.

The first rule (in file order) whose match takes a frame acts on it; a frame no rule takes is
forwarded unchanged. Every rule and injection counts what it did; :meth:`Injector.summary`
is the JSON the command writes at exit.
"""
from __future__ import annotations

import heapq
import math
import random
import selectors
import socket
import struct
import time
from array import array
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import msgpack  # type: ignore[import-untyped]

from servo_rt.bus.schedule import Injection, Rule, Schedule
from servo_rt.canopen import frames as f

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TS = struct.Struct("@ll")
_ANC = socket.CMSG_SPACE(_TS.size)
LATENCY_SAMPLES = 200_000          # forwarding latencies kept for the summary (the first ones)


@dataclass(frozen=True)
class Endpoint:
    """One udp_multicast bus: python-can's group and port."""

    group: str
    port: int


@dataclass
class RuleCounts:
    matched: int = 0
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    passed: int = 0              # matched, but the rate said no
    not_applicable: int = 0      # corrupt kind that does not fit the frame (sent unchanged)
    first_sync: int | None = None   # SYNC index (since the epoch) of the first action
    last_sync: int | None = None
    actions_at: list[int] = field(default_factory=list)   # SYNC index of each action (capped)


@dataclass
class InjectionCounts:
    sent: int = 0
    first_sync: int | None = None
    last_sync: int | None = None
    started_at: float | None = None   # monotonic s


def open_receiver(ep: Endpoint) -> socket.socket:
    """A socket that receives the bus as python-can's UdpMulticastBus does."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        s.bind(("", ep.port))
        req = socket.inet_aton(ep.group) + struct.pack("@I", socket.INADDR_ANY)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, req)
        s.setblocking(False)
    except OSError:
        s.close()
        raise
    return s


def open_sender() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 1))
    s.bind(("", 0))
    return s


def pack_frame(cob: int, data: bytes, timestamp: float) -> bytes:
    """A classic 11-bit data frame as python-can's pack_message packs it."""
    return msgpack.packb({"timestamp": timestamp, "arbitration_id": cob,
                          "is_extended_id": False, "is_remote_frame": False,
                          "is_error_frame": False, "channel": None, "dlc": len(data),
                          "data": data, "is_fd": False, "bitrate_switch": False,
                          "error_state_indicator": False}, use_bin_type=True)


def injection_frame(inj: Injection) -> tuple[int, bytes]:
    """(COB-ID, data) of one frame of ``inj``."""
    if inj.kind == "emcy":
        reg = f.ERR_REG_GENERIC
        return f.COB_EMCY + inj.node, f.Emcy(inj.code, reg).encode()
    if inj.kind == "nmt_reset":
        return f.COB_NMT, f.encode_nmt(f.NmtCommand.RESET_NODE, inj.node)
    if inj.kind == "sync":
        return f.COB_SYNC, f.encode_sync(inj.counter)
    return inj.cob_id, inj.data


class Injector:
    """The bridge. :meth:`run` until :meth:`stop`; :meth:`summary` for the counts."""

    def __init__(self, schedule: Schedule, daemon_side: Endpoint, drive_side: Endpoint,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if daemon_side.port == drive_side.port:
            raise ValueError("the two sides need two UDP ports (a socket receives every "
                             "group joined on its port)")
        self.schedule = schedule
        self.sides = {"down": drive_side, "up": daemon_side}     # where a direction sends to
        self.clock = clock
        self.rng = random.Random(schedule.seed)
        self.rule_counts = {r.name: RuleCounts() for r in schedule.rules}
        self.inj_counts = {j.name: InjectionCounts() for j in schedule.injections}
        self._window_hits = {r.name: 0 for r in schedule.rules}
        self._burst_left = {r.name: 0 for r in schedule.rules}
        self.forwarded = {"up": 0, "down": 0}
        self.received = {"up": 0, "down": 0}
        self.own_echoes = 0
        self.undecodable = 0
        self.send_errors = 0
        self.syncs = 0                    # SYNCs received from the daemon side
        self.epoch_sync: int | None = None
        self.epoch_t: float | None = None
        self.latency = array("d")         # s, kernel receive stamp -> sent
        self._heap: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._held: dict[str, tuple[int, bytes] | None] = {"up": None, "down": None}
        self._stop = False
        self._rx: dict[str, socket.socket] = {}
        self._tx: socket.socket | None = None
        self._tx_port = -1
        if schedule.arm == "start":
            self.arm()

    # ------------------------------------------------------------------ set-up
    def open(self) -> None:
        self._rx = {"down": open_receiver(self.sides["up"]),      # from the daemon
                    "up": open_receiver(self.sides["down"])}       # from the drive
        self._tx = open_sender()
        self._tx_port = self._tx.getsockname()[1]

    def close(self) -> None:
        for s in (*self._rx.values(), self._tx):
            if s is not None:
                s.close()
        self._rx, self._tx = {}, None

    def stop(self, *_: object) -> None:
        self._stop = True

    def arm(self, *_: object) -> None:
        """The epoch is now (``arm = "signal"``: SIGUSR1)."""
        if self.epoch_t is None:
            self.epoch_sync, self.epoch_t = self.syncs, self.clock()

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        sel = selectors.DefaultSelector()
        for direction, s in self._rx.items():
            sel.register(s, selectors.EVENT_READ, direction)
        try:
            while not self._stop:
                now = self.clock()
                timeout = min(0.05, max(0.0, self._next_due(now) - now))
                for key, _ in sel.select(timeout):
                    self._drain(key.fileobj, key.data)  # type: ignore[arg-type]
                now = self.clock()
                self._due_delayed(now)
                self._due_injections(now)
        finally:
            sel.close()
            for direction in ("up", "down"):
                self._release_held(direction)

    def _drain(self, sock: socket.socket, direction: str) -> None:
        while True:
            try:
                raw, anc, _, addr = sock.recvmsg(256, _ANC)
            except BlockingIOError:
                return
            if addr[1] == self._tx_port:
                self.own_echoes += 1
                continue
            self.received[direction] += 1
            stamp = None
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, ns = _TS.unpack(data[:_TS.size])
                    stamp = sec + ns * 1e-9
            self._frame(direction, raw, stamp)

    def _frame(self, direction: str, raw: bytes, stamp: float | None) -> None:
        try:
            d = msgpack.unpackb(raw, raw=False)
            cob, data = int(d["arbitration_id"]), bytes(d.get("data") or b"")
        except Exception:      # noqa: BLE001 -- any undecodable datagram is forwarded as is
            self.undecodable += 1
            self._send(direction, raw, stamp)
            return
        if direction == "down" and cob == f.COB_SYNC:
            self.syncs += 1
            if self.epoch_t is None and self.schedule.arm == "first-sync":
                self.epoch_sync, self.epoch_t = self.syncs - 1, self.clock()
        rule = self._rule_for(direction, cob)
        if rule is None:
            self._send(direction, raw, stamp)
            return
        self._act(rule, direction, d, cob, data, raw, stamp)

    def _since_epoch(self) -> tuple[float, float] | None:
        """(SYNCs, s) since the epoch, or None before it."""
        if self.epoch_t is None or self.epoch_sync is None:
            return None
        return max(0, self.syncs - 1 - self.epoch_sync), self.clock() - self.epoch_t

    def sync_index(self) -> int:
        """The SYNC index since the epoch of the frame at hand (-1 before the epoch)."""
        e = self._since_epoch()
        return -1 if e is None else int(e[0])

    def _rule_for(self, direction: str, cob: int) -> Rule | None:
        e = self._since_epoch()
        if e is None:
            return None
        n_sync, t = e
        for r in self.schedule.rules:
            m = r.match
            if not m.frame_matches(direction, cob):
                continue
            if not (m.syncs[0] <= n_sync < m.syncs[1] and m.seconds[0] <= t < m.seconds[1]):
                continue
            hit = self._window_hits[r.name]
            self._window_hits[r.name] = hit + 1
            if not m.frames[0] <= hit < m.frames[1] or (hit - int(m.frames[0])) % m.every:
                continue
            return r
        return None

    def _act(self, r: Rule, direction: str, d: dict[str, Any], cob: int, data: bytes,
             raw: bytes, stamp: float | None) -> None:
        c = self.rule_counts[r.name]
        c.matched += 1
        if r.action == "drop" and self._burst_left[r.name] > 0:
            self._burst_left[r.name] -= 1
        elif self.rng.random() >= r.rate:
            c.passed += 1
            self._send(direction, raw, stamp)
            return
        elif r.action == "drop":
            self._burst_left[r.name] = r.burst - 1
        self._acted(c)
        if r.action == "drop":
            c.dropped += 1
        elif r.action == "delay":
            c.delayed += 1
            self._later(self.clock() + r.periods * self.schedule.period_s, direction, raw)
        elif r.action == "duplicate":
            c.duplicated += 1
            for _ in range(1 + r.copies):
                self._send(direction, raw, stamp)
        elif r.action == "reorder":
            c.reordered += 1
            self._release_held(direction)
            self._held[direction] = (self._seq, raw)
            self._later(self.clock() + self.schedule.period_s, direction, b"")   # fallback
        else:
            new = self._corrupt(r, cob, data)
            if new is None:
                c.not_applicable += 1
                self._send(direction, raw, stamp)
                return
            c.corrupted += 1
            d = {**d, "arbitration_id": new[0], "data": new[1], "dlc": len(new[1])}
            self._send(direction, msgpack.packb(d, use_bin_type=True), stamp)

    def _acted(self, c: RuleCounts) -> None:
        i = self.sync_index()
        c.first_sync = i if c.first_sync is None else c.first_sync
        c.last_sync = i
        if len(c.actions_at) < 10_000:
            c.actions_at.append(i)

    @staticmethod
    def _corrupt(r: Rule, cob: int, data: bytes) -> tuple[int, bytes] | None:
        if r.corrupt == "length":
            n = r.length if r.length is not None else max(0, len(data) - 1)
            if n == len(data):
                n = len(data) + 1 if len(data) < 8 else len(data) - 1
            return cob, (data + bytes(8))[:n]
        if r.corrupt == "cob_id":
            other = (cob & 0x780) | ((cob & 0x7F) % 127 + 1)
            return (r.new_cob_id if r.new_cob_id is not None else other), data
        if r.corrupt == "sdo":
            if cob & 0x780 not in (f.COB_SDO_TX, f.COB_SDO_RX) or not data:
                return None
            return cob, bytes([0xE0]) + data[1:]     # command specifier 7: not defined
        if cob != f.COB_SYNC or len(data) != 1:      # sync_counter
            return None
        return cob, bytes([(data[0] - 1 + r.jump) % 240 + 1])

    # ------------------------------------------------------------------ sending
    def _send(self, direction: str, raw: bytes, stamp: float | None = None) -> None:
        ep = self.sides[direction]
        assert self._tx is not None
        try:
            self._tx.sendto(raw, (ep.group, ep.port))
        except OSError:
            self.send_errors += 1
            return
        self.forwarded[direction] += 1
        if stamp is not None and len(self.latency) < LATENCY_SAMPLES:
            self.latency.append(time.time() - stamp)
        held = self._held[direction]
        if held is not None:            # reorder: the held frame goes after this one
            self._held[direction] = None
            self._send(direction, held[1])

    def _release_held(self, direction: str) -> None:
        held = self._held[direction]
        if held is not None:
            self._held[direction] = None
            self._send(direction, held[1])

    def _later(self, due: float, direction: str, raw: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (due, self._seq, direction, raw))

    def _due_delayed(self, now: float) -> None:
        while self._heap and self._heap[0][0] <= now:
            _, _, direction, raw = heapq.heappop(self._heap)
            if raw:
                self._send(direction, raw)
            else:                         # the reorder fallback: nothing came after it
                self._release_held(direction)

    # ------------------------------------------------------------------ injections
    def _start_of(self, j: Injection, c: InjectionCounts, now: float) -> float | None:
        if c.started_at is not None:
            return c.started_at
        e = self._since_epoch()
        if e is None:
            return None
        n_sync, t = e
        if (j.at_sync is not None and n_sync >= j.at_sync) or \
                (j.at_s is not None and t >= j.at_s):
            c.started_at = now
        return c.started_at

    def _due_injections(self, now: float) -> None:
        for j in self.schedule.injections:
            c = self.inj_counts[j.name]
            t0 = self._start_of(j, c, now)
            if t0 is None or c.sent >= j.count:
                continue
            due = j.count if j.rate_hz <= 0 else min(j.count, int((now - t0) * j.rate_hz) + 1)
            cob, data = injection_frame(j)
            while c.sent < due:
                self._send(j.towards, pack_frame(cob, data, time.time()))
                c.sent += 1
                i = self.sync_index()
                c.first_sync = i if c.first_sync is None else c.first_sync
                c.last_sync = i

    def _next_due(self, now: float) -> float:
        due = self._heap[0][0] if self._heap else math.inf
        for j in self.schedule.injections:
            c = self.inj_counts[j.name]
            if c.started_at is None:
                if self.epoch_t is not None and j.at_s is not None:
                    due = min(due, self.epoch_t + j.at_s)
            elif c.sent < j.count:
                due = min(due, c.started_at + (c.sent / j.rate_hz if j.rate_hz > 0 else 0))
        return due

    # ------------------------------------------------------------------ results
    def summary(self) -> dict[str, Any]:
        lat = sorted(self.latency)

        def q(p: float) -> float | None:
            return lat[min(len(lat) - 1, int(p * len(lat)))] if lat else None

        return {
            "schedule": self.schedule.source, "period_s": self.schedule.period_s,
            "epoch_sync": self.epoch_sync, "syncs": self.syncs,
            "received": dict(self.received), "forwarded": dict(self.forwarded),
            "own_echoes": self.own_echoes, "undecodable": self.undecodable,
            "send_errors": self.send_errors,
            "latency_s": {"n": len(lat), "p50": q(0.5), "p99": q(0.99),
                          "max": lat[-1] if lat else None},
            "rules": {k: asdict(v) for k, v in self.rule_counts.items()},
            "injections": {k: {kk: vv for kk, vv in asdict(v).items() if kk != "started_at"}
                           for k, v in self.inj_counts.items()},
        }


__all__ = ["Endpoint", "InjectionCounts", "Injector", "RuleCounts", "injection_frame",
           "open_receiver", "open_sender", "pack_frame"]
