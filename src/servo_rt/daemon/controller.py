"""What the control server drives: the :class:`Controller` interface, and a fake one.

The server (server.py) parses and checks every request, then calls one method here. A method
returns a JSON-ready dict (the reply's ``result``) or raises
:class:`~servo_rt.daemon.state.CommandRefused` (an error reply with its code); anything else it
raises becomes an ``internal`` error reply and the server stays up. Methods run on the
server's thread, never on the loop thread, and must return quickly (hand work to the loop
through lock-free queues, as the C segment queue is).

:class:`FakeController` implements it without CAN or C core, for tests and for trying the
protocol (``servo-rt ctl`` against ``python -m servo_rt.daemon.server --fake``).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from servo_rt.daemon.protocol import Limits, Waypoint
from servo_rt.daemon.state import CommandRefused, FaultReason, StateMachine
from servo_rt.daemon.telemetry import TelemetryRing


class Controller(Protocol):
    def limits(self) -> Mapping[str, Limits]:
        """Axis name -> its limits. ``axis`` arguments below are a name, or None = all axes
        (move and append always get a name)."""

    def enable(self, axis: str | None) -> dict[str, Any]: ...

    def disable(self, axis: str | None) -> dict[str, Any]: ...

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None,
             joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        """Start a move from the current state (all waypoints accepted, or none).
        ``options``: profile, feedforward, accel, more (docs/control-protocol.md).
        ``joints``: a joint-space move instead (joint -> its waypoints, the same durations):
        every joint named starts and arrives on the same tick."""

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None,
               joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        """Stream more waypoints onto the running move (all or none)."""

    def stop(self, axis: str | None) -> dict[str, Any]: ...

    def quick_stop(self, axis: str | None) -> dict[str, Any]: ...

    def fault_reset(self, axis: str | None) -> dict[str, Any]: ...

    def status(self) -> dict[str, Any]:
        """state, position, following error, queue depth, loop statistics."""

    def telemetry(self) -> TelemetryRing | None:
        """The ring that `subscribe` reads (None: no telemetry)."""


class FakeController:
    """A controller without hardware: a state machine, a waypoint list and a telemetry ring.

    Waypoints "run" only when the test says so (:meth:`advance`), so the motion is exactly
    observable; every call is recorded in :attr:`calls`.
    """

    def __init__(self, axes: Mapping[str, Limits] | None = None, ring: int = 4096,
                 queue_cap: int = 1000) -> None:
        self._limits = dict(axes) if axes else {"joint1": Limits(-3.0, 3.0, 10.0, 100.0, 1e4)}
        self.sm = StateMachine()
        self.queue: list[Waypoint] = []
        self.queue_cap = queue_cap
        self.position = 0.0
        self.ring = TelemetryRing(ring)
        self.calls: list[tuple[str, Any]] = []
        self.last_options: dict[str, Any] = {}    # of the last move/append
        self.k = 0

    def limits(self) -> Mapping[str, Limits]:
        return self._limits

    def _ok(self) -> dict[str, Any]:
        return {"state": self.sm.state.value, "queue_depth": len(self.queue)}

    def enable(self, axis: str | None) -> dict[str, Any]:
        self.calls.append(("enable", axis))
        self.sm.enable()
        return self._ok()

    def disable(self, axis: str | None) -> dict[str, Any]:
        self.calls.append(("disable", axis))
        self.sm.disable()
        self.queue.clear()
        return self._ok()

    def _room(self, wps: Sequence[Waypoint]) -> None:
        if len(self.queue) + len(wps) > self.queue_cap:
            raise CommandRefused(f"queue full: {len(self.queue)} waypoints queued, room for "
                                 f"{self.queue_cap - len(self.queue)}", code="busy")

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None,
             joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        self.calls.append(("move", axis))
        self.last_options = dict(options or {})
        if joints:
            waypoints = next(iter(joints.values()))
        self._room(waypoints)
        self.sm.move()
        self.queue = list(waypoints)
        return self._ok()

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None,
               joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        self.calls.append(("append", axis))
        self.last_options = dict(options or {})
        if joints:
            waypoints = next(iter(joints.values()))
        self._room(waypoints)
        self.sm.append()
        self.queue.extend(waypoints)
        return self._ok()

    def stop(self, axis: str | None) -> dict[str, Any]:
        self.calls.append(("stop", axis))
        self.sm.stop()
        self.queue.clear()
        return self._ok()

    def quick_stop(self, axis: str | None) -> dict[str, Any]:
        self.calls.append(("quick-stop", axis))
        self.sm.quick_stop()
        self.queue.clear()
        return self._ok()

    def fault_reset(self, axis: str | None) -> dict[str, Any]:
        self.calls.append(("fault-reset", axis))
        self.sm.fault_reset()
        return self._ok()

    def status(self) -> dict[str, Any]:
        snap = self.sm.snapshot.as_dict()
        return {**snap, "axes": {name: {"position": self.position, "following_error": 0.0,
                                        "queue_depth": len(self.queue)}
                                 for name in self._limits},
                "loop": {"ticks": self.k, "overruns": 0}}

    def telemetry(self) -> TelemetryRing | None:
        return self.ring

    # ---- test hooks --------------------------------------------------------------------------
    def advance(self, ticks: int = 1, dt: float = 0.0005) -> None:
        """Run `ticks` ticks: write telemetry; the first queued waypoint completes per call."""
        for _ in range(ticks):
            self.ring.push(self.k, self.k * dt, self.position, self.position, 0.0, 0.0, 0)
            self.k += 1
        if self.queue:
            self.position = self.queue.pop(0).q
            if not self.queue:
                self.sm.motion_done()
        elif self.sm.state.name == "STOPPING":
            self.sm.stopped()

    def inject_fault(self, reason: FaultReason, detail: str = "") -> None:
        self.sm.fault(reason, detail)
        self.queue.clear()
