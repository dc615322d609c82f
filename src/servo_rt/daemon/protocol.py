"""The control protocol: line-delimited JSON over a Unix-domain socket (docs/control-protocol.md).

One request per line, one reply per request, in order::

    -> {"id": 7, "cmd": "move", "axis": "joint1", "waypoints": [{"q": 1.0, "T": 0.5}]}
    <- {"id": 7, "ok": true, "result": {...}}
    <- {"id": 8, "ok": false, "error": {"code": "bad-waypoint", "message": "waypoints[0].T: ..."}}

Telemetry of a ``subscribe`` arrives as event lines ``{"event": "telemetry", ...}`` without
an ``id``. Everything here is pure (no sockets): :func:`parse_request` checks a line completely
and raises :class:`ProtocolError` naming the problem; the server turns that into an error reply.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

PROTOCOL_VERSION = 1
MAX_WAYPOINTS = 1_000              # per request (the C segment queue holds 1024 segments)
MAX_DECIMATION = 1_000_000

# error codes (stable strings; docs/control-protocol.md)
E_JSON = "bad-json"                # the line is not JSON, or not UTF-8
E_REQUEST = "bad-request"          # not an object, or a missing / wrong-type / unknown field
E_UNKNOWN = "unknown-command"
E_WAYPOINT = "bad-waypoint"        # NaN, T <= 0, beyond the limits, ...
E_TOO_LONG = "line-too-long"
E_STATE = "state"                  # not allowed in the daemon's state (e.g. move while IDLE)
E_AXIS = "unknown-axis"
E_BUSY = "busy"                    # too many clients, queue full, ...
E_PERMISSION = "permission"        # the peer's user may not use the socket ([control] allow_*)
E_INTERNAL = "internal"            # a bug in servo-rt; the daemon stays up

COMMANDS = ("enable", "disable", "move", "append", "stop", "quick-stop", "fault-reset",
            "status", "subscribe", "unsubscribe", "ping")

# the fields each command accepts beside "id" and "cmd"
_FIELDS: dict[str, tuple[str, ...]] = {
    "enable": ("axis",), "disable": ("axis",),
    "move": ("axis", "joints", "waypoints", "profile", "feedforward", "accel", "ramp",
             "time_scale", "more"),
    "append": ("axis", "joints", "waypoints", "feedforward", "more"), "stop": ("axis",),
    "quick-stop": ("axis",),
    "fault-reset": ("axis",), "status": (), "subscribe": ("decimation", "fields"),
    "unsubscribe": (), "ping": (),
}
_REQUIRED: dict[str, tuple[str, ...]] = {"move": ("waypoints",), "append": ("waypoints",)}
_WP_KEYS = ("q", "v", "a", "j", "T")


class ProtocolError(Exception):
    """A request that cannot be carried out; ``code`` is one of the E_* strings."""

    def __init__(self, code: str, message: str, req_id: Any = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.req_id = req_id


@dataclass(frozen=True)
class Limits:
    """What a waypoint may ask for, axis side (from the configuration's [axes.limits])."""

    position_min_rad: float = -math.inf
    position_max_rad: float = math.inf
    velocity_rad_s: float = math.inf
    acceleration_rad_s2: float = math.inf
    jerk_rad_s3: float = math.inf


@dataclass(frozen=True)
class Waypoint:
    """A target: reach q (rad) T seconds (> 0) after the previous waypoint (or after the move
    starts, for the first). v, a, j (rad/s, rad/s^2, rad/s^3) None = unknown: the planner
    chooses them (a *singular* waypoint, as in servo_rt.planner)."""

    q: float
    T: float
    v: float | None = None
    a: float | None = None
    j: float | None = None

    def as_dict(self) -> dict[str, float | None]:
        return {"q": self.q, "v": self.v, "a": self.a, "j": self.j, "T": self.T}


@dataclass(frozen=True)
class Request:
    id: Any                    # echoed in the reply (number, string or null)
    cmd: str
    axis: str | None = None
    waypoints: tuple[Waypoint, ...] = ()
    decimation: int = 1
    fields: tuple[str, ...] | None = None
    options: Mapping[str, Any] | None = None   # move/append: profile, feedforward, accel, more
    joints: Mapping[str, tuple[Waypoint, ...]] | None = None   # joint-space move/append


PROFILES = ("septic", "trapezoid")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def parse_waypoint(raw: Any, where: str, limits: Limits) -> Waypoint:
    """One waypoint, object ``{"q":..,"v":..,"a":..,"j":..,"T":..}`` or list ``[q, v, a, j, T]``."""
    if isinstance(raw, list):
        if len(raw) != 5:
            raise ProtocolError(E_WAYPOINT, f"{where}: a list waypoint is [q, v, a, j, T] "
                                            f"(5 entries), got {len(raw)}")
        raw = dict(zip(_WP_KEYS, raw))
    elif isinstance(raw, dict):
        unknown = sorted(set(raw) - set(_WP_KEYS))
        if unknown:
            raise ProtocolError(E_WAYPOINT, f"{where}.{unknown[0]}: unknown field "
                                            f"(a waypoint has {', '.join(_WP_KEYS)})")
    else:
        raise ProtocolError(E_WAYPOINT, f"{where}: expected an object or a list "
                                        f"[q, v, a, j, T], got {_jtype(raw)}")
    vals: dict[str, float | None] = {}
    for key in _WP_KEYS:
        v = raw.get(key)
        if v is None:
            if key in ("q", "T"):
                raise ProtocolError(E_WAYPOINT, f"{where}.{key}: required (a number), "
                                                f"got {'null' if key in raw else 'nothing'}")
            vals[key] = None
            continue
        if not _is_number(v):
            raise ProtocolError(E_WAYPOINT, f"{where}.{key}: expected a number or null, "
                                            f"got {_jtype(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise ProtocolError(E_WAYPOINT, f"{where}.{key}: must be finite, got {v!r}")
        vals[key] = v
    q, T = vals["q"], vals["T"]
    assert q is not None and T is not None
    if not T > 0:
        raise ProtocolError(E_WAYPOINT, f"{where}.T: duration must be > 0 s, got {T:g}")
    if not limits.position_min_rad <= q <= limits.position_max_rad:
        raise ProtocolError(E_WAYPOINT, f"{where}.q: {q:g} rad is beyond the position limits "
                                        f"[{limits.position_min_rad:g}, "
                                        f"{limits.position_max_rad:g}] rad")
    for key, lim, unit in (("v", limits.velocity_rad_s, "rad/s"),
                           ("a", limits.acceleration_rad_s2, "rad/s^2"),
                           ("j", limits.jerk_rad_s3, "rad/s^3")):
        x = vals[key]
        if x is not None and abs(x) > lim:
            raise ProtocolError(E_WAYPOINT, f"{where}.{key}: |{x:g}| {unit} is beyond the "
                                            f"limit {lim:g} {unit}")
    return Waypoint(q=q, T=T, v=vals["v"], a=vals["a"], j=vals["j"])


def decode_line(line: bytes) -> Any:
    """JSON value of one line (without its newline); ProtocolError(E_JSON) if it is not JSON."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError(E_JSON, f"not UTF-8 at byte {exc.start}") from None
    try:
        # NaN / Infinity (which Python's json.dumps writes) are decoded, so that the field
        # check can name the field: "waypoints[0].q: must be finite, got nan"
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        msg = exc.msg if isinstance(exc, json.JSONDecodeError) else "nested too deeply"
        col = f" at column {exc.colno}" if isinstance(exc, json.JSONDecodeError) else ""
        raise ProtocolError(E_JSON, f"malformed JSON{col}: {msg}") from None


def parse_request(doc: Any, limits_of: Mapping[str, Limits] | None = None,
                  default_axis: str | None = None) -> Request:
    """Check a decoded request completely; ``limits_of`` maps axis names to their limits."""
    if not isinstance(doc, dict):
        raise ProtocolError(E_REQUEST, f"a request is a JSON object, got {_jtype(doc)}")
    req_id = doc.get("id")
    if req_id is not None and not (isinstance(req_id, (str, int)) and not isinstance(req_id, bool)):
        raise ProtocolError(E_REQUEST, f"id: expected a number, a string or null, got "
                                       f"{_jtype(req_id)}")
    if isinstance(req_id, str) and len(req_id) > 200:
        raise ProtocolError(E_REQUEST, "id: longer than 200 characters")
    cmd = doc.get("cmd")
    if cmd is None:
        raise ProtocolError(E_REQUEST, "cmd: missing", req_id)
    if not isinstance(cmd, str):
        raise ProtocolError(E_REQUEST, f"cmd: expected a string, got {_jtype(cmd)}", req_id)
    if cmd not in _FIELDS:
        shown = cmd if len(cmd) <= 40 else cmd[:40] + "..."
        raise ProtocolError(E_UNKNOWN, f"unknown command {shown!r} (commands: "
                                       f"{', '.join(COMMANDS)})", req_id)
    allowed = set(_FIELDS[cmd]) | {"id", "cmd"}
    unknown = sorted(k for k in doc if k not in allowed)
    if unknown:
        raise ProtocolError(E_REQUEST, f"{cmd}: unknown field {unknown[0]!r} (fields: "
                                       f"{', '.join(_FIELDS[cmd]) or 'none'})", req_id)
    for key in _REQUIRED.get(cmd, ()):
        if key not in doc:
            raise ProtocolError(E_REQUEST, f"{cmd}: {key}: missing", req_id)

    axis = None
    if "axis" in _FIELDS[cmd]:
        axis = doc.get("axis", default_axis)
        if axis is not None and not isinstance(axis, str):
            raise ProtocolError(E_REQUEST, f"axis: expected a string, got {_jtype(axis)}", req_id)
        if limits_of is not None and axis is not None and axis not in limits_of:
            raise ProtocolError(E_AXIS, f"axis: no axis {axis!r} (axes: "
                                        f"{', '.join(limits_of)})", req_id)
        if axis is None and limits_of is not None and len(limits_of) > 1 and cmd in (
                "move", "append") and "joints" not in doc:
            raise ProtocolError(E_REQUEST, f"{cmd}: axis (one joint) or joints: required "
                                           f"with several axes ({', '.join(limits_of)})",
                                req_id)

    waypoints: tuple[Waypoint, ...] = ()
    joints: dict[str, tuple[Waypoint, ...]] | None = None
    if "joints" in doc:
        try:
            joints = parse_joint_waypoints(doc, limits_of or {})
        except ProtocolError as exc:
            exc.req_id = req_id
            raise
        if "axis" in doc:
            raise ProtocolError(E_REQUEST, f"{cmd}: give axis (one joint) or joints, not both",
                                req_id)
        axis = None
    elif "waypoints" in doc:
        raw = doc["waypoints"]
        if not isinstance(raw, list):
            raise ProtocolError(E_REQUEST, f"waypoints: expected a list, got {_jtype(raw)}", req_id)
        if not raw:
            raise ProtocolError(E_WAYPOINT, "waypoints: empty list", req_id)
        if len(raw) > MAX_WAYPOINTS:
            raise ProtocolError(E_WAYPOINT, f"waypoints: {len(raw)} in one request, more than "
                                            f"{MAX_WAYPOINTS}; stream them with append", req_id)
        lim = Limits()
        if limits_of is not None:
            lim_axis = axis if axis is not None else next(iter(limits_of), None)
            if lim_axis is not None:
                lim = limits_of[lim_axis]
        try:
            waypoints = tuple(parse_waypoint(w, f"waypoints[{i}]", lim) for i, w in enumerate(raw))
        except ProtocolError as exc:
            exc.req_id = req_id
            raise

    options: dict[str, Any] | None = None
    if cmd in ("move", "append"):
        options = {}
        prof = doc.get("profile", "septic")
        if prof not in PROFILES:
            raise ProtocolError(E_REQUEST, f"profile: expected one of {', '.join(PROFILES)}, "
                                           f"got {prof!r}", req_id)
        options["profile"] = prof
        for key in ("feedforward", "more", "time_scale"):
            if key in doc and doc[key] is not None:
                if not isinstance(doc[key], bool):
                    raise ProtocolError(E_REQUEST, f"{key}: expected true or false, got "
                                                   f"{_jtype(doc[key])}", req_id)
                options[key] = doc[key]
        if "accel" in doc and doc["accel"] is not None:
            a = doc["accel"]
            if not _is_number(a) or not math.isfinite(a) or not a > 0:
                raise ProtocolError(E_REQUEST, f"accel: expected a number > 0 rad/s^2, got "
                                               f"{a!r}", req_id)
            if prof != "trapezoid":
                raise ProtocolError(E_REQUEST, "accel: only with profile trapezoid", req_id)
            options["accel"] = float(a)
        if "ramp" in doc and doc["ramp"] is not None:
            r = doc["ramp"]
            if not _is_number(r) or not math.isfinite(r) or not r > 0:
                raise ProtocolError(E_REQUEST, f"ramp: expected a number > 0 s, got {r!r}",
                                    req_id)
            if prof != "trapezoid":
                raise ProtocolError(E_REQUEST, "ramp: only with profile trapezoid", req_id)
            if "accel" in options:
                raise ProtocolError(E_REQUEST, "accel and ramp: give one (ramp: the same "
                                    "acceleration time for every joint)", req_id)
            options["ramp"] = float(r)
        if options.get("time_scale") and options.get("more"):
            raise ProtocolError(E_REQUEST, "time_scale: scales a whole request; not with more "
                                "(a stream continues at its own pace)", req_id)

    decimation = 1
    fields: tuple[str, ...] | None = None
    if cmd == "subscribe":
        decimation = doc.get("decimation", 1)
        if isinstance(decimation, bool) or not isinstance(decimation, int):
            raise ProtocolError(E_REQUEST, f"decimation: expected an integer, got "
                                           f"{_jtype(decimation)}", req_id)
        if not 1 <= decimation <= MAX_DECIMATION:
            raise ProtocolError(E_REQUEST, f"decimation: must be 1..{MAX_DECIMATION} ticks, "
                                           f"got {decimation}", req_id)
        raw_fields = doc.get("fields")
        if raw_fields is not None:
            if not isinstance(raw_fields, list) or not all(isinstance(f, str) for f in raw_fields):
                raise ProtocolError(E_REQUEST, "fields: expected a list of strings", req_id)
            fields = tuple(raw_fields)
    return Request(req_id, cmd, axis, waypoints, decimation, fields, options, joints)


def parse_joint_waypoints(doc: Mapping[str, Any], limits_of: Mapping[str, Limits]
                          ) -> dict[str, tuple[Waypoint, ...]]:
    """``"joints": [names], "waypoints": [{"T": s, "q": [..], "v": [..] | null, ...}]``: one
    duration per waypoint for every joint named, values in the order of ``joints`` (null:
    unknown, the planner chooses it; q required). Each joint's values are checked against
    its own limits; the result maps each joint to its waypoints."""
    names = doc["joints"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ProtocolError(E_REQUEST, "joints: expected a non-empty list of axis names")
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ProtocolError(E_REQUEST, f"joints: {dup!r} given twice")
    for n in names:
        if limits_of and n not in limits_of:
            raise ProtocolError(E_AXIS, f"joints: no axis {n!r} (axes: {', '.join(limits_of)})")
    raw = doc.get("waypoints")
    if not isinstance(raw, list):
        raise ProtocolError(E_REQUEST, f"waypoints: expected a list, got {_jtype(raw)}")
    if not raw:
        raise ProtocolError(E_WAYPOINT, "waypoints: empty list")
    if len(raw) > MAX_WAYPOINTS:
        raise ProtocolError(E_WAYPOINT, f"waypoints: {len(raw)} in one request, more than "
                                        f"{MAX_WAYPOINTS}; stream them with append")
    out: dict[str, list[Waypoint]] = {n: [] for n in names}
    for k, w in enumerate(raw):
        where = f"waypoints[{k}]"
        if not isinstance(w, dict):
            raise ProtocolError(E_WAYPOINT, f"{where}: expected an object "
                                            f'{{"T": s, "q": [..], ...}}, got {_jtype(w)}')
        unknown = sorted(set(w) - set(_WP_KEYS))
        if unknown:
            raise ProtocolError(E_WAYPOINT, f"{where}.{unknown[0]}: unknown field (a "
                                            f"joint-space waypoint has {', '.join(_WP_KEYS)})")
        cols: dict[str, list[Any]] = {}
        for key in ("q", "v", "a", "j"):
            v = w.get(key)
            if v is None and key != "q":
                cols[key] = [None] * len(names)
                continue
            if not isinstance(v, list) or len(v) != len(names):
                raise ProtocolError(E_WAYPOINT, f"{where}.{key}: expected a list of "
                                                f"{len(names)} values (one per joint: "
                                                f"{', '.join(names)})"
                                                + ("" if key == "q" else " or null"))
            cols[key] = v
        for i, n in enumerate(names):
            one = {"T": w.get("T"), **{key: cols[key][i] for key in cols}}
            out[n].append(parse_waypoint(one, f"{where}.{n}", limits_of.get(n, Limits())))
    return {n: tuple(v) for n, v in out.items()}


def _jtype(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", int: "a number", float: "a number", str: "a string",
            list: "a list", dict: "an object"}.get(type(v), type(v).__name__)


# ---- encoding ----------------------------------------------------------------------------------

def _clean(o: Any) -> Any:
    """JSON-ready: NaN/inf -> null, tuples -> lists, numpy scalars -> Python."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "item") and callable(o.item):  # numpy scalar
        return _clean(o.item())
    return o


def encode(msg: Mapping[str, Any]) -> bytes:
    return json.dumps(_clean(dict(msg)), separators=(",", ":"), allow_nan=False).encode() + b"\n"


def ok_reply(req_id: Any, result: Any = None) -> bytes:
    return encode({"id": req_id, "ok": True, "result": result if result is not None else {}})


def error_reply(req_id: Any, code: str, message: str) -> bytes:
    return encode({"id": req_id, "ok": False, "error": {"code": code, "message": message}})


def telemetry_event(samples: Sequence[Mapping[str, Any]], dropped: int = 0) -> bytes:
    return encode({"event": "telemetry", "samples": list(samples), "dropped": dropped})


def request_line(cmd: str, req_id: Any = None, **fields: Any) -> bytes:
    """A request line for clients (waypoints given as Waypoint, dict or list)."""
    msg: dict[str, Any] = {"id": req_id, "cmd": cmd}
    for k, v in fields.items():
        if v is None:
            continue
        if k == "waypoints":
            v = [w.as_dict() if isinstance(w, Waypoint) else w for w in v]
        msg[k] = v
    return encode(msg)


def planner_waypoints(start: tuple[float, float, float, float], wps: Sequence[Waypoint]):
    """The move as servo_rt.planner waypoints: the start state first, T shifted to the
    planner's convention (T on waypoint i = duration from i to i+1)."""
    from servo_rt.planner import Waypoint as PWaypoint

    out = [PWaypoint(*start, T=wps[0].T if wps else None)]
    for i, w in enumerate(wps):
        nxt = wps[i + 1].T if i + 1 < len(wps) else None
        out.append(PWaypoint(w.q, w.v, w.a, w.j, nxt))
    return out
