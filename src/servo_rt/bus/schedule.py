"""The schedule of the bus fault injector (``servo-rt inject --schedule FILE``), from TOML.

A schedule names the bus period (the unit of ``delay``), when counting starts (the epoch:
the first SYNC the injector sees, SIGUSR1 with ``arm = "signal"``, or the injector's start
with ``arm = "start"``: the boot's SDO traffic comes before any SYNC), the rules applied to
forwarded frames and the frames injected. Example::

    period_s = 0.002               # s, one bus cycle
    arm = "first-sync"             # or "signal": windows count from SIGUSR1
    seed = 1

    [[rule]]
    name = "lose-tpdo1"
    action = "drop"                # drop | delay | duplicate | reorder | corrupt
    direction = "up"               # up: drive -> daemon, down: daemon -> drive, both
    function = ["tpdo1"]           # nmt sync emcy tpdo1..4 rpdo1..4 sdo_tx sdo_rx heartbeat
    node = 1
    syncs = [1000, 3000]           # window in SYNCs since the epoch [from, to)
    rate = 0.01                    # drop: probability per matched frame
    burst = 1                      # drop: frames dropped from each drop on

    [[inject]]
    kind = "emcy"                  # emcy | nmt_reset | sync | frame
    node = 1
    at_sync = 2000                 # first one at this SYNC (or at_s = seconds)
    rate_hz = 1000.0
    count = 500

Every key is checked: an unknown key is named with a suggestion, a bad value with its file,
rule and key (:class:`~servo_rt.errors.InputError`).
"""
from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_rt.canopen import frames as f
from servo_rt.errors import InputError
from servo_rt.inputs import did_you_mean, read_text, unknown_key

ACTIONS = ("drop", "delay", "duplicate", "reorder", "corrupt")
DIRECTIONS = ("up", "down", "both")
CORRUPTIONS = ("length", "cob_id", "sdo", "sync_counter")
INJECTIONS = ("emcy", "nmt_reset", "sync", "frame")
ARMS = ("first-sync", "signal", "start")

#: CANopen function codes (the COB-ID's upper 4 bits) by the name a rule uses.
FUNCTIONS: dict[str, int] = {
    "nmt": 0x000, "sync": 0x080, "emcy": 0x080, "tpdo1": 0x180, "rpdo1": 0x200,
    "tpdo2": 0x280, "rpdo2": 0x300, "tpdo3": 0x380, "rpdo3": 0x400, "tpdo4": 0x480,
    "rpdo4": 0x500, "sdo_tx": 0x580, "sdo_rx": 0x600, "heartbeat": 0x700,
}

_TOP = {"period_s", "arm", "seed", "rule", "inject"}
_RULE = {"name", "action", "direction", "cob_id", "function", "node", "syncs", "seconds",
         "frames", "every", "rate", "burst", "periods", "copies", "corrupt", "length",
         "new_cob_id", "jump"}
_INJECT = {"name", "kind", "node", "at_sync", "at_s", "rate_hz", "count", "code", "counter",
           "cob_id", "data", "direction"}


@dataclass(frozen=True)
class Match:
    """Which forwarded frames a rule takes. Empty tuples match everything."""

    direction: str = "both"
    cob_ids: tuple[int, ...] = ()
    functions: tuple[str, ...] = ()
    node: int | None = None
    syncs: tuple[float, float] = (0.0, math.inf)      # [from, to) SYNCs since the epoch
    seconds: tuple[float, float] = (0.0, math.inf)    # [from, to) s since the epoch
    frames: tuple[float, float] = (0.0, math.inf)     # [from, to) of the frames matched so far
    every: int = 1                                    # every n-th of the frames in the window

    def frame_matches(self, direction: str, cob: int) -> bool:
        """The frame-only part (direction, COB-ID, function, node); not the windows."""
        if self.direction != "both" and direction != self.direction:
            return False
        if self.cob_ids and cob not in self.cob_ids:
            return False
        if self.functions and not any(_function_is(name, cob) for name in self.functions):
            return False
        return self.node is None or (cob & 0x7F) == self.node


def _function_is(name: str, cob: int) -> bool:
    fn, nid = cob & 0x780, cob & 0x7F
    if name == "sync":
        return cob == f.COB_SYNC
    if name == "emcy":
        return fn == 0x080 and nid != 0
    if name == "nmt":
        return cob == 0
    return fn == FUNCTIONS[name] and nid != 0


@dataclass(frozen=True)
class Rule:
    name: str
    action: str
    match: Match
    rate: float = 1.0          # drop, duplicate, corrupt: probability per matched frame
    burst: int = 1             # drop: frames dropped from each drop on (a burst)
    periods: float = 1.0       # delay: periods of period_s
    copies: int = 1            # duplicate: extra copies
    corrupt: str = ""          # corrupt: CORRUPTIONS
    length: int | None = None  # corrupt length: the new data length (default: one less)
    new_cob_id: int | None = None   # corrupt cob_id: the COB-ID sent instead (default +1 node)
    jump: int = 10             # corrupt sync_counter: counter advanced by this much


@dataclass(frozen=True)
class Injection:
    name: str
    kind: str
    node: int = 1
    at_sync: float | None = None
    at_s: float | None = None
    rate_hz: float = 0.0       # 0: all ``count`` at once
    count: int = 1
    code: int = 0x1000         # emcy: the error code (generic error)
    counter: int | None = None  # sync: the counter byte (1..240), None: no counter
    cob_id: int = 0            # frame
    data: bytes = b""          # frame
    direction: str = "up"      # frame: up (to the daemon) or down (to the drive)

    @property
    def towards(self) -> str:
        """The direction the injected frames travel."""
        if self.kind == "emcy":
            return "up"
        if self.kind in ("nmt_reset", "sync"):
            return "down"
        return self.direction


@dataclass(frozen=True)
class Schedule:
    period_s: float = 0.002
    arm: str = "first-sync"
    seed: int = 0
    rules: tuple[Rule, ...] = ()
    injections: tuple[Injection, ...] = field(default_factory=tuple)
    source: str = "<schedule>"

    @classmethod
    def load(cls, path: str | Path) -> Schedule:
        text = read_text(path, "--schedule")
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_mapping(doc, str(path))

    @classmethod
    def from_mapping(cls, doc: Mapping[str, Any], source: str = "<schedule>") -> Schedule:
        _known(source, "", doc, _TOP)
        t = _Table(source, "", doc)
        period = t.number("period_s", 0.002, lo=1e-5, hi=10.0)
        arm = t.choice("arm", "first-sync", ARMS)
        seed = t.integer("seed", 0, 0, 2**63 - 1)
        rules = tuple(_rule(source, i, r) for i, r in enumerate(t.tables("rule")))
        injections = tuple(_injection(source, i, r) for i, r in enumerate(t.tables("inject")))
        names = [r.name for r in rules] + [j.name for j in injections]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"{source}: name {dup[0]!r} is used twice (rule and inject "
                             f"names must be unique: they key the summary)")
        return cls(period, arm, seed, rules, injections, source)


def _known(src: str, where: str, data: Mapping[str, Any], known: set[str]) -> None:
    for key in data:
        if key not in known:
            raise unknown_key(src, f"{where}{key}", known)


@dataclass
class _Table:
    """Typed reads of one TOML table; errors name the file and the key path."""

    src: str
    where: str
    data: Mapping[str, Any]

    def fail(self, key: str, why: str) -> InputError:
        return InputError(f"{self.src}: {self.where}{key}: {why}")

    def number(self, key: str, default: float, lo: float = -math.inf,
               hi: float = math.inf) -> float:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.fail(key, f"expected a number, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(key, f"{v!r} is not in {lo:g}..{hi:g}")
        return float(v)

    def integer(self, key: str, default: int, lo: int, hi: int) -> int:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"expected an integer, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(key, f"{v!r} is not in {lo}..{hi}")
        return int(v)

    def opt_integer(self, key: str, lo: int, hi: int) -> int | None:
        return None if key not in self.data else self.integer(key, 0, lo, hi)

    def opt_number(self, key: str, lo: float, hi: float) -> float | None:
        return None if key not in self.data else self.number(key, 0.0, lo, hi)

    def choice(self, key: str, default: str, choices: Sequence[str]) -> str:
        v = self.data.get(key, default)
        if v not in choices:
            hint = did_you_mean(str(v), choices) if isinstance(v, str) else ""
            raise self.fail(key, f"{v!r} is not one of {', '.join(choices)}{hint}")
        return str(v)

    def string(self, key: str, default: str) -> str:
        v = self.data.get(key, default)
        if not isinstance(v, str) or not v:
            raise self.fail(key, f"expected a non-empty string, got {v!r}")
        return v

    def window(self, key: str) -> tuple[float, float]:
        v = self.data.get(key)
        if v is None:
            return (0.0, math.inf)
        if (not isinstance(v, list) or len(v) != 2 or
                any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v)
                or not 0 <= v[0] < v[1]):
            raise self.fail(key, f"expected [from, to) with 0 <= from < to, got {v!r}")
        return (float(v[0]), float(v[1]))

    def ints(self, key: str, lo: int, hi: int) -> tuple[int, ...]:
        v = self.data.get(key, [])
        items = v if isinstance(v, list) else [v]
        for x in items:
            if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
                raise self.fail(key, f"expected integers {lo}..{hi:#x}, got {v!r}")
        return tuple(items)

    def names(self, key: str, known: Sequence[str]) -> tuple[str, ...]:
        v = self.data.get(key, [])
        items = v if isinstance(v, list) else [v]
        for x in items:
            if x not in known:
                hint = did_you_mean(str(x), known) if isinstance(x, str) else ""
                raise self.fail(key, f"{x!r} is not one of {', '.join(known)}{hint}")
        return tuple(items)

    def tables(self, key: str) -> list[Mapping[str, Any]]:
        v = self.data.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, Mapping) for x in v):
            raise self.fail(key, f"expected [[{key}]] tables, got {v!r}")
        return v


def _named(src: str, kind: str, i: int, data: Mapping[str, Any],
           known: set[str]) -> tuple[_Table, str]:
    """The ``i``-th [[kind]] table, its keys checked; errors name it by index and name."""
    _known(src, f"{kind}[{i}].", data, known)
    t = _Table(src, f"{kind}[{i}].", data)
    name = t.string("name", f"{kind}{i}")
    t.where = f"{kind}[{i}] ({name})."
    return t, name


def _rule(src: str, i: int, data: Mapping[str, Any]) -> Rule:
    t, name = _named(src, "rule", i, data, _RULE)
    action = t.choice("action", "", ACTIONS) if "action" in data else None
    if action is None:
        raise t.fail("action", f"missing (one of {', '.join(ACTIONS)})")
    node = t.opt_integer("node", 1, 127)
    match = Match(t.choice("direction", "both", DIRECTIONS), t.ints("cob_id", 0, 0x7FF),
                  t.names("function", tuple(FUNCTIONS)), node, t.window("syncs"),
                  t.window("seconds"), t.window("frames"), t.integer("every", 1, 1, 10**9))
    corrupt = t.choice("corrupt", "", CORRUPTIONS) if action == "corrupt" else ""
    if action != "corrupt" and "corrupt" in data:
        raise t.fail("corrupt", f"only for action = 'corrupt' (this rule is {action!r})")
    return Rule(name, action, match, rate=t.number("rate", 1.0, 0.0, 1.0),
                burst=t.integer("burst", 1, 1, 10**9),
                periods=t.number("periods", 1.0, 0.0, 1e4),
                copies=t.integer("copies", 1, 1, 100), corrupt=corrupt,
                length=t.opt_integer("length", 0, 8),
                new_cob_id=t.opt_integer("new_cob_id", 0, 0x7FF),
                jump=t.integer("jump", 10, 1, 239))


def _injection(src: str, i: int, data: Mapping[str, Any]) -> Injection:
    t, name = _named(src, "inject", i, data, _INJECT)
    if "kind" not in data:
        raise t.fail("kind", f"missing (one of {', '.join(INJECTIONS)})")
    kind = t.choice("kind", "", INJECTIONS)
    at_sync = t.opt_number("at_sync", 0.0, 1e12)
    at_s = t.opt_number("at_s", 0.0, 1e9)
    if (at_sync is None) == (at_s is None):
        raise t.fail("at_sync", "give exactly one of at_sync (SYNCs) and at_s (s) since the "
                                "epoch")
    raw = data.get("data", "")
    try:
        payload = bytes.fromhex(raw) if isinstance(raw, str) else None
    except ValueError:
        payload = None
    if payload is None or len(payload) > 8:
        raise t.fail("data", f"expected up to 8 bytes as hex, e.g. \"2B 40 60\", got {raw!r}")
    if kind == "frame" and "cob_id" not in data:
        raise t.fail("cob_id", "missing (the frame's COB-ID)")
    return Injection(name, kind, t.integer("node", 1, 1, 127), at_sync, at_s,
                     t.number("rate_hz", 0.0, 0.0, 1e5), t.integer("count", 1, 1, 10**9),
                     t.integer("code", 0x1000, 0, 0xFFFF), t.opt_integer("counter", 1, 240),
                     t.integer("cob_id", 0, 0, 0x7FF), payload,
                     t.choice("direction", "up", ("up", "down")))


__all__ = ["ACTIONS", "CORRUPTIONS", "FUNCTIONS", "INJECTIONS", "Injection", "Match", "Rule",
           "Schedule"]
