"""Heartbeat consumer (with timeout) and EMCY consumer of the master."""
from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from servo_rt.canopen import frames as f


@dataclass
class NodeLiveness:
    state: f.NmtState | None = None
    last_seen: float | None = None      # s, monotonic clock of the receiver
    bootups: int = 0
    lost: bool = False


@dataclass
class HeartbeatConsumer:
    """Tracks heartbeats and boot-ups; a node is lost when no heartbeat came for ``timeout``."""

    timeout: float = 0.3                # s; CiA 301 0x1016: a bit more than the producer time
    nodes: dict[int, NodeLiveness] = field(default_factory=dict)
    dropped: int = 0
    on_bootup: Callable[[int], None] | None = None

    def watch(self, node_id: int) -> None:
        self.nodes.setdefault(node_id, NodeLiveness())

    def on_frame(self, node_id: int, data: bytes, now: float) -> None:
        try:
            state = f.decode_heartbeat(data)
        except f.FrameError:
            self.dropped += 1
            return
        n = self.nodes.setdefault(node_id, NodeLiveness())
        n.state, n.last_seen, n.lost = state, now, False
        if state == f.NmtState.BOOTUP:
            n.bootups += 1
            if self.on_bootup is not None:
                self.on_bootup(node_id)

    def restart(self, now: float) -> None:
        """Frames reach the consumer again after a gap in which nobody read the bus (the
        hand-over from the boot to the cyclic exchange): the timeout counts from ``now``."""
        for n in self.nodes.values():
            if not n.lost:
                n.last_seen = now

    def check(self, now: float) -> list[int]:
        """Nodes newly lost since the last check (a watched node that was never seen is
        lost once ``timeout`` passed since the first check)."""
        lost = []
        for nid, n in self.nodes.items():
            if n.last_seen is None:
                n.last_seen = now
            if not n.lost and now - n.last_seen > self.timeout:
                n.lost = True
                lost.append(nid)
        return lost


@dataclass(frozen=True)
class EmcyEvent:
    node_id: int
    emcy: f.Emcy
    time: float


@dataclass
class EmcyConsumer:
    history: deque[EmcyEvent] = field(default_factory=lambda: deque(maxlen=64))
    dropped: int = 0
    on_emcy: Callable[[EmcyEvent], None] | None = None
    active: dict[int, int] = field(default_factory=dict)   # node -> error code (0: none)

    def on_frame(self, node_id: int, data: bytes, now: float) -> None:
        try:
            emcy = f.decode_emcy(data)
        except f.FrameError:
            self.dropped += 1
            return
        ev = EmcyEvent(node_id, emcy, now)
        self.history.append(ev)
        self.active[node_id] = emcy.error_code
        if self.on_emcy is not None:
            self.on_emcy(ev)
