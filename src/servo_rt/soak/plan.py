"""What the soak asks for: random joint-space moves inside the limits, and random bad requests.

Pure (a numpy Generator in, JSON-ready requests out), so the tests can check both without a
daemon: every move's waypoints lie inside the position limits, its durations keep the septic
peak velocity (35/16 * distance / T for a rest-to-rest piece) under a fraction of the limit;
every bad request names the error code the daemon must answer with.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from servo_rt.daemon import protocol as P

SEPTIC_PEAK = 35.0 / 16.0      # peak velocity of a rest-to-rest septic piece, x distance / T
MIN_T = 0.25                   # s, shortest waypoint duration asked for


@dataclass(frozen=True)
class MoveBox:
    """Where random moves go (axis side, the units of the daemon's configuration): the
    position limits shrunk by ``span`` around their middle, a velocity budget that is a
    fraction of the velocity limit."""

    q_min: float                # rad
    q_max: float                # rad
    v_max: float                # rad/s, budget for the planned peak velocity

    @classmethod
    def from_limits(cls, lim: P.Limits, span: float = 0.05, v_share: float = 0.5,
                    q_cap: float = 300.0) -> MoveBox:
        lo = lim.position_min_rad if math.isfinite(lim.position_min_rad) else -q_cap
        hi = lim.position_max_rad if math.isfinite(lim.position_max_rad) else q_cap
        mid, half = (lo + hi) / 2, min((hi - lo) / 2 * span, q_cap)
        v = lim.velocity_rad_s if math.isfinite(lim.velocity_rad_s) else 100.0
        return cls(mid - half, mid + half, v * v_share)


def random_move(rng: np.random.Generator, joint: str, q0: float, box: MoveBox,
                max_waypoints: int = 3) -> dict[str, Any]:
    """A ``move`` request in joint space (``joints`` + waypoints with one q per joint) from
    q0: 1..max_waypoints random targets inside the box, each reached in a time that keeps
    the peak velocity of a rest-to-rest septic piece within the budget. The intermediate
    waypoints are stops (v = a = j = 0): with the velocities left to the planner a short
    piece between two long ones can exceed the limit (seen: 507 rad/s for a 500 limit)."""
    n = int(rng.integers(1, max_waypoints + 1))
    wps: list[dict[str, Any]] = []
    q = q0
    for i in range(n):
        target = float(rng.uniform(box.q_min, box.q_max))
        T = max(MIN_T, SEPTIC_PEAK * abs(target - q) / box.v_max * float(rng.uniform(1, 1.5)))
        w: dict[str, Any] = {"T": round(T, 4), "q": [target]}
        if i < n - 1:
            w.update(v=[0.0], a=[0.0], j=[0.0])
        wps.append(w)
        q = target
    return {"cmd": "move", "joints": [joint], "waypoints": wps}


@dataclass(frozen=True)
class BadRequest:
    what: str
    line: bytes          # one line, newline included
    codes: tuple[str, ...]   # the error codes the daemon may answer with (protocol.E_*)


def bad_requests(joint: str, lim: P.Limits, max_line: int) -> list[BadRequest]:
    """Requests the daemon must refuse while a move runs (protocol errors, not state)."""
    def line(doc: Any) -> bytes:
        return json.dumps(doc).encode() + b"\n"

    beyond = lim.position_max_rad + 1.0 if math.isfinite(lim.position_max_rad) else 1e12
    far = lim.position_max_rad if math.isfinite(lim.position_max_rad) else 1e6
    return [
        BadRequest("malformed JSON", b'{"cmd": "move", "waypoints": [\n', (P.E_JSON,)),
        BadRequest("invalid UTF-8", b'{"cmd": "\xff\xfe"}\n', (P.E_JSON,)),
        BadRequest("not an object", b"[1, 2, 3]\n", (P.E_REQUEST,)),
        BadRequest("unknown command", line({"cmd": "dance"}), (P.E_UNKNOWN,)),
        BadRequest("unknown field", line({"cmd": "status", "verbose": True}), (P.E_REQUEST,)),
        BadRequest("unknown axis", line({"cmd": "append", "axis": "joint99",
                                         "waypoints": [{"q": 1, "T": 1}]}), (P.E_AXIS,)),
        BadRequest("NaN position", b'{"cmd": "append", "waypoints": [{"q": NaN, "T": 1}]}\n',
                   (P.E_WAYPOINT,)),
        BadRequest("T = 0", line({"cmd": "append", "joints": [joint],
                                  "waypoints": [{"T": 0, "q": [1.0]}]}), (P.E_WAYPOINT,)),
        BadRequest("beyond the position limit",
                   line({"cmd": "append", "joints": [joint],
                         "waypoints": [{"T": 1, "q": [beyond]}]}), (P.E_WAYPOINT,)),
        BadRequest("wrong joint count", line({"cmd": "append", "joints": [joint],
                                              "waypoints": [{"T": 1, "q": [1, 2]}]}),
                   (P.E_WAYPOINT,)),
        # refused either way: while moving (state), or as beyond the velocity limit
        BadRequest("move too fast", line({"cmd": "move", "joints": [joint],
                                          "waypoints": [{"T": 0.01, "q": [far]}]}),
                   (P.E_STATE, P.E_WAYPOINT)),
        BadRequest("oversized line", b'{"cmd": "ping", "pad": "' + b"x" * (max_line + 16)
                   + b'"}\n', (P.E_TOO_LONG,)),
    ]


__all__ = ["MIN_T", "SEPTIC_PEAK", "BadRequest", "MoveBox", "bad_requests", "random_move"]
