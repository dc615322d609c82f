"""The daemon's configuration: ``servo-rt run --config axis.toml`` (docs/configuration.md).

The file is TOML, read with :mod:`tomllib`, and checked completely before anything starts:
unknown keys, missing keys, wrong types and out-of-range values raise
:class:`~servo_rt.errors.InputError` with the file and the key path, e.g.
``axis.toml: axes[0].pid.kp: must be >= 0, got -1``.

Units are in the key names or in docs/configuration.md: rad, rad/s, rad/s^2, rad/s^3, N*m, s,
counts. Every axis says on which side of its gear its positions, limits, PID and torque are
(``side = "motor"`` or ``"link"``); the encoder says on which side it sits. Conversion to the
drive's units (counts, per-mille of rated torque) happens once, in the CAN layer, from these
numbers.
"""
from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from servo_rt.errors import InputError
from servo_rt.inputs import check_memory, did_you_mean, read_text, unknown_key

OVERRUN_POLICIES = ("skip", "catch-up")
EXCHANGES = ("auto", "c", "python")
MODES = ("cst", "csp", "csv", "ip")
SIDES = ("motor", "link")
FF_REFERENCES = ("load", "motor")
DEFAULT_SOCKET = "/run/servo-rt/control.sock"


# ---- the dataclasses -----------------------------------------------------------------------

@dataclass(frozen=True)
class BusSection:
    """[bus]: python-can interface, channel and bitrate (bit/s); see servo_rt.bus.config."""

    interface: str | None
    channel: str | int | None
    bitrate: int | None
    options: Mapping[str, Any]
    allow_network: bool
    name: str = "bus0"                  # what [[axes]] bus = "..." refers to

    def bus_config(self):
        from servo_rt.bus.config import BusConfig

        return BusConfig(self.interface, self.channel, self.bitrate, dict(self.options),
                         self.allow_network)


@dataclass(frozen=True)
class LoopSection:
    """[loop]: the real-time loop thread."""

    period_s: float = 0.0005            # s, control period (2 kHz)
    overrun: str = "skip"               # "skip" missed deadlines or "catch-up" (run them late)
    overrun_fault_after: int = 0        # consecutive overruns that raise FAULT (0: never)
    rt_priority: int = 80               # SCHED_FIFO 1..99 for the loop thread; 0: do not ask
    cpu: int = -1                       # CPU to pin the loop thread to; -1: no affinity
    mlockall: bool = True               # lock the process' memory (current and future)
    switch_interval_s: float = 2e-5     # sys.setswitchinterval while the loop runs; 0: keep
    feedback_timeout_ticks: int = 3     # ticks without a TPDO before FAULT (feedback lost)
    tpdo_wait: float = 0.3              # periods a tick waits for a TPDO that is not in yet
    compute_ahead: bool = True          # compute a tick once its TPDOs are in, send at its deadline
    wake_early_us: float = 0.0          # us, wake this long before each deadline and spin to it
    exchange: str = "auto"              # cyclic CAN exchange: "c" (one C call per tick),
                                        # "python", or "auto" (C where the bus allows it)


@dataclass(frozen=True)
class EncoderSection:
    counts_per_rev: int                 # counts per revolution of the shaft it sits on
    side: str = "motor"                 # "motor" or "link"


@dataclass(frozen=True)
class PidSection:
    """PID on the position error (servo_rt.core.PidParams); axis side units."""

    kp: float                           # N*m/rad
    ki: float = 0.0                     # N*m/(rad*s)
    kd: float = 0.0                     # N*m*s/rad
    d_tau: float = 0.0                  # s, derivative low-pass time constant (0: none)
    i_limit: float = 0.0                # N*m, integral clamp (0: integrator off)


@dataclass(frozen=True)
class FeedForwardSection:
    """Fourth-order feed-forward: physical model (J1, J2, b1, b2, k) or gains (a4..a1, k)."""

    enabled: bool = False
    reference: str = "load"             # PID compares with the load reference or the motor one
    model: str = "none"                 # "physical", "gains" or "none"
    J1: float = 0.0                     # kg*m^2, motor-side inertia
    J2: float = 0.0                     # kg*m^2, load inertia
    b1: float = 0.0                     # N*m*s/rad
    b2: float = 0.0                     # N*m*s/rad
    a4: float = 0.0                     # N*m per rad/s^4 (times k)
    a3: float = 0.0                     # N*m per rad/s^3 (times k)
    a2: float = 0.0                     # N*m per rad/s^2 (times k)
    a1: float = 0.0                     # N*m per rad/s (times k)
    k: float = 1.0                      # N*m/rad stiffness (physical) or divisor (gains)


@dataclass(frozen=True)
class FrictionSection:
    """Friction feed-forward (servo_rt.core.FrictionFF), axis side units: adds
    tau_c * tanh(v / v_eps) + b * v to the feed-forward torque, v the motor velocity
    consistent with the reference (docs/configuration.md)."""

    enabled: bool = True
    tau_c: float = 0.0                  # N*m, Coulomb friction
    v_eps: float = 1.0                  # rad/s, smoothing velocity of the Coulomb term
    b: float = 0.0                      # N*m*s/rad, viscous friction


@dataclass(frozen=True)
class LimitsSection:
    """Limits on the axis side; exceeding them is refused (waypoints) or a FAULT (running)."""

    position_min_rad: float
    position_max_rad: float
    velocity_rad_s: float
    acceleration_rad_s2: float
    torque_nm: float                    # saturation of the command (PID + FF): PidParams.out_limit
    following_error_rad: float
    jerk_rad_s3: float = math.inf       # inf: not checked
    torque_saturation_s: float = 0.1    # s saturated in a row before FAULT

    def saturation_ticks(self, period_s: float) -> int:
        """Ticks saturated in a row before FAULT at this period (0: never)."""
        return math.ceil(self.torque_saturation_s / period_s) if self.torque_saturation_s > 0 \
            else 0


@dataclass(frozen=True)
class SdoWrite:
    """[[axes.sdo]]: one SDO write at boot (its data type comes from the EDS)."""

    index: int
    subindex: int
    value: int | float | str
    where: str = ""                     # the key path, for messages


@dataclass(frozen=True)
class PdoChannel:
    """One [[axes.pdo.rpdo]] / [[axes.pdo.tpdo]] entry: the objects of one PDO, in order."""

    objects: tuple[str | int, ...]      # "0x6040", "0x60C1:1" or EDS names
    cob_id: int | None = None           # None ("auto"): the predefined connection set
    transmission: int = 1               # transmission type (1: every SYNC)
    where: str = ""


@dataclass(frozen=True)
class PdoSection:
    """[axes.pdo]: the PDO mapping wanted instead of the one derived from the EDS and mode."""

    rpdo: tuple[PdoChannel, ...]
    tpdo: tuple[PdoChannel, ...]


@dataclass(frozen=True)
class AxisSection:
    name: str
    node_id: int                        # CANopen node-ID 1..127
    mode: str                           # "cst" (servo-rt closes the loop) or "csp" (the drive does)
    side: str                           # side of q, limits, PID and torque: "motor" or "link"
    gear_ratio: float                   # motor revolutions per link revolution (> 0)
    encoder: EncoderSection
    pid: PidSection | None              # required in cst, refused in csp
    feedforward: FeedForwardSection
    limits: LimitsSection
    rated_torque_nm: float = 0.0        # motor rated torque (0x6076), motor side; 0: read from drive
    heartbeat_timeout_s: float = 0.1    # s without the drive's heartbeat before FAULT
    sync_timeout_s: float = 0.0         # s without SYNC before the DRIVE faults (0x2010);
                                        # 0: 20 periods, at least 2 ms
    bus: str = ""                       # name of its bus ([bus] or one of [[buses]]); "": first
    fault_group: int = 0                # a fault on one axis stops every axis of its group
    eds: str = ""                       # EDS/DCF of the drive (resolved path); "": the bundled one
    sdo: tuple[SdoWrite, ...] = ()      # [[axes.sdo]] writes at boot, in order
    pdo: PdoSection | None = None       # [axes.pdo]; None: derived from the EDS and the mode
    csv_position_gain_per_s: float = 30.0   # 1/s, CSV: target velocity = reference velocity +
                                            # this * following error (our position loop)
    friction: FrictionSection | None = None  # [axes.friction]; None: no friction feed-forward

    def counts_to_rad(self, counts: float) -> float:
        """Encoder counts -> axis-side angle (rad)."""
        rad = float(counts) * 2.0 * math.pi / self.encoder.counts_per_rev
        if self.encoder.side == self.side:
            return rad
        return rad / self.gear_ratio if self.encoder.side == "motor" else rad * self.gear_ratio

    def rad_to_counts(self, rad: float) -> float:
        """Axis-side angle (rad) -> encoder counts (not rounded)."""
        return rad / self.counts_to_rad(1.0)

    def friction_ff(self):
        """The C core's friction feed-forward of this axis (None: [axes.friction] not given)."""
        from servo_rt.core import FrictionFF

        f = self.friction
        return None if f is None else FrictionFF(f.enabled, f.tau_c, f.v_eps, f.b)

    def pid_params(self, dt: float):
        """The C core's PID parameters for this axis at control period dt (s)."""
        from servo_rt.core import PidParams

        if self.pid is None:
            if self.mode == "cst":
                raise InputError(f"axes[{self.name}].pid: axis in mode {self.mode} has no PID")
            # the drive closes the loops: the command is the feed-forward alone (sent as
            # torque offset), saturated at the torque limit
            return PidParams(kp=0.0, ki=0.0, kd=0.0, d_tau=0.0, i_limit=0.0,
                             out_limit=self.limits.torque_nm, dt=dt)
        p = self.pid
        return PidParams(kp=p.kp, ki=p.ki, kd=p.kd, d_tau=p.d_tau, i_limit=p.i_limit,
                         out_limit=self.limits.torque_nm, dt=dt)


@dataclass(frozen=True)
class ControlSection:
    """[control]: the Unix-domain control socket (docs/control-protocol.md)."""

    socket: str = DEFAULT_SOCKET
    mode: int = 0o660                   # file mode of the socket; no access for others allowed
    group: str = ""                     # group to chown the socket to ("": the process' group)
    max_line_bytes: int = 1 << 16       # longest request line accepted (json.loads holds the
                                        # GIL: 0.9 ms for 70 kB, 6.6 ms for 700 kB measured)
    max_clients: int = 16
    # peers (SO_PEERCRED, Linux) allowed beside the daemon's own user and root: uids, and
    # gids (primary or supplementary group of the peer's user); TOML: names or numbers
    allow_users: tuple[int, ...] = ()
    allow_groups: tuple[int, ...] = ()


@dataclass(frozen=True)
class TelemetrySection:
    """[telemetry]: recording and the ring that `subscribe` reads."""

    file: str = ""                      # .npz or .csv written on exit; "": no recording
    decimation: int = 1                 # record every n-th tick
    ring_s: float = 10.0                # s of samples kept in memory


@dataclass(frozen=True)
class DaemonConfig:
    source: str
    buses: tuple[BusSection, ...]
    loop: LoopSection
    axes: tuple[AxisSection, ...]
    control: ControlSection
    telemetry: TelemetrySection

    @property
    def bus(self) -> BusSection:
        """The first (for one bus: the only) bus."""
        return self.buses[0]

    def bus_of(self, ax: AxisSection) -> BusSection:
        """The bus an axis is on."""
        for b in self.buses:
            if b.name == (ax.bus or self.buses[0].name):
                return b
        raise KeyError(ax.bus)

    def axis(self, name: str) -> AxisSection:
        for ax in self.axes:
            if ax.name == name:
                return ax
        raise KeyError(name)


def _keys(cls: type, *, drop: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The TOML keys of a section: its dataclass fields (less the derived ones)."""
    return tuple(f.name for f in fields(cls) if f.name not in drop)


KEYS_TOP = _keys(DaemonConfig, drop=("source",)) + ("bus",)
KEYS_BUS = _keys(BusSection)
KEYS_LOOP = _keys(LoopSection)
KEYS_AXIS = _keys(AxisSection)
KEYS_SDO = ("index", "subindex", "value")
KEYS_PDO = ("rpdo", "tpdo")
KEYS_PDO_CHANNEL = ("objects", "cob_id", "transmission")
KEYS_ENCODER = _keys(EncoderSection)
KEYS_PID = _keys(PidSection)
KEYS_FRICTION = _keys(FrictionSection)
KEYS_FEEDFORWARD = _keys(FeedForwardSection, drop=("model",))
KEYS_LIMITS = _keys(LimitsSection)
KEYS_CONTROL = _keys(ControlSection)
KEYS_TELEMETRY = _keys(TelemetrySection)
#: bytes per sample of the telemetry ring (servo_rt.daemon.telemetry.TelemetryRing: int64 k,
#: five float64, int32 status)
RING_SAMPLE_BYTES = 8 + 5 * 8 + 4


# ---- the reader ------------------------------------------------------------------------------

class _Table:
    """One TOML table being read: tracks the keys used so that the rest are 'unknown'."""

    def __init__(self, data: Any, path: str, src: str, known: tuple[str, ...] = ()) -> None:
        self.src = src
        self.path = path
        if not isinstance(data, Mapping):
            self.fail("", f"expected a table, got {_tname(data)}")
        self.data = data
        self.used: set[str] = set()
        self.known = known
        # unknown keys first: a typo (kpp) is named as such, not as the key it misses (kp)
        for key in data:
            if known and key not in known:
                raise unknown_key(self.src, self.where(key), known)

    def where(self, key: str) -> str:
        if not key:
            return self.path
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, msg: str) -> None:
        raise InputError(f"{self.src}: {self.where(key)}: {msg}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, required: bool) -> Any:
        self.used.add(key)
        if key not in self.data:
            if required:
                self.fail(key, "missing (required)")
            return None
        return self.data[key]

    def number(self, key: str, default: float | None = None, *, ge: float | None = None,
               gt: float | None = None, le: float | None = None, allow_inf: bool = False) -> float:
        v = self.raw(key, default is None)
        if v is None:
            return float(default)  # type: ignore[arg-type]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"expected a number, got {_tname(v)} {v!r}")
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            self.fail(key, f"must be finite, got {v!r}")
        if ge is not None and not v >= ge:
            self.fail(key, f"must be >= {ge:g}, got {v:g}")
        if gt is not None and not v > gt:
            self.fail(key, f"must be > {gt:g}, got {v:g}")
        if le is not None and not v <= le:
            self.fail(key, f"must be <= {le:g}, got {v:g}")
        return v

    def integer(self, key: str, default: int | None = None, *, ge: int | None = None,
                le: int | None = None) -> int:
        v = self.raw(key, default is None)
        if v is None:
            return int(default)  # type: ignore[arg-type]
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"expected an integer, got {_tname(v)} {v!r}")
        if ge is not None and v < ge:
            self.fail(key, f"must be >= {ge}, got {v}")
        if le is not None and v > le:
            self.fail(key, f"must be <= {le}, got {v}")
        return int(v)

    def boolean(self, key: str, default: bool | None = None) -> bool:
        v = self.raw(key, default is None)
        if v is None:
            return bool(default)
        if not isinstance(v, bool):
            self.fail(key, f"expected true or false, got {_tname(v)} {v!r}")
        return v

    def string(self, key: str, default: str | None = None, *,
               choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key, default is None)
        if v is None:
            return str(default)
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {_tname(v)} {v!r}")
        if choices is not None and v not in choices:
            self.fail(key, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def table(self, key: str, required: bool = True, *,
              known: tuple[str, ...] = ()) -> _Table | None:
        v = self.raw(key, required)
        if v is None:
            return None
        return _Table(v, self.where(key), self.src, known)

    def finish(self) -> None:
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            raise unknown_key(self.src, self.where(unknown[0]), self.known or self.used)


def _tname(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def _bus(t: _Table, name: str = "bus0") -> BusSection:
    if t.has("name"):
        name = t.string("name")
        if not name or not name.replace("-", "").replace("_", "").isalnum():
            t.fail("name", f"must be a non-empty name of letters, digits, '-' and '_'; "
                           f"got {name!r}")
    interface = t.raw("interface", False)
    channel = t.raw("channel", False)
    bitrate = t.raw("bitrate", False)
    options = t.raw("options", False)
    allow = t.raw("allow_network", False)
    if interface is not None and not isinstance(interface, str):
        t.fail("interface", f"expected a string, got {_tname(interface)} {interface!r}")
    if channel is not None and (isinstance(channel, bool) or not isinstance(channel, (str, int))):
        t.fail("channel", f"expected a string or integer, got {_tname(channel)} {channel!r}")
    if bitrate is not None:
        t.integer("bitrate", ge=1000, le=1_000_000)
    if options is not None and not isinstance(options, Mapping):
        t.fail("options", f"expected a table, got {_tname(options)}")
    if allow is not None:
        t.boolean("allow_network")
    t.finish()
    section = BusSection(interface, channel, bitrate, dict(options or {}), bool(allow), name)
    # python-can's own checks (known interface names, ...), with the file name in front
    try:
        from servo_rt.bus.config import BusConfig
    except ImportError:  # the CAN layer is not importable: keep our own checks only
        return section
    try:
        BusConfig.from_mapping({k: v for k, v in t.data.items() if k != "name"},
                               where=t.path or "bus")
    except InputError as exc:
        raise InputError(f"{t.src}: {exc}") from None
    return section


def _loop(t: _Table | None) -> LoopSection:
    d = LoopSection()
    if t is None:
        return d
    s = LoopSection(
        period_s=t.number("period_s", d.period_s, ge=1e-5, le=1.0),
        overrun=t.string("overrun", d.overrun, choices=OVERRUN_POLICIES),
        overrun_fault_after=t.integer("overrun_fault_after", d.overrun_fault_after, ge=0),
        rt_priority=t.integer("rt_priority", d.rt_priority, ge=0, le=99),
        cpu=t.integer("cpu", d.cpu, ge=-1, le=4095),
        mlockall=t.boolean("mlockall", d.mlockall),
        switch_interval_s=t.number("switch_interval_s", d.switch_interval_s, ge=0.0, le=0.1),
        feedback_timeout_ticks=t.integer("feedback_timeout_ticks", d.feedback_timeout_ticks,
                                         ge=1, le=10_000),
        tpdo_wait=t.number("tpdo_wait", d.tpdo_wait, ge=0.0, le=100.0),
        compute_ahead=t.boolean("compute_ahead", d.compute_ahead),
        wake_early_us=t.number("wake_early_us", d.wake_early_us, ge=0.0, le=1e6),
        exchange=t.string("exchange", d.exchange, choices=EXCHANGES),
    )
    if s.wake_early_us * 1e-6 >= s.period_s / 2:
        t.fail("wake_early_us", f"must be less than half the period ({s.period_s * 5e5:g} us), "
                                f"got {s.wake_early_us:g}")
    if 0 < s.switch_interval_s < 1e-6:
        t.fail("switch_interval_s",
               f"must be 0 (keep Python's) or >= 1e-06 s, got {s.switch_interval_s:g}")
    t.finish()
    return s


def _encoder(t: _Table) -> EncoderSection:
    e = EncoderSection(counts_per_rev=t.integer("counts_per_rev", ge=1, le=1 << 40),
                       side=t.string("side", "motor", choices=SIDES))
    t.finish()
    return e


def _pid(t: _Table) -> PidSection:
    p = PidSection(kp=t.number("kp", ge=0.0), ki=t.number("ki", 0.0, ge=0.0),
                   kd=t.number("kd", 0.0, ge=0.0), d_tau=t.number("d_tau", 0.0, ge=0.0),
                   i_limit=t.number("i_limit", 0.0, ge=0.0))
    t.finish()
    return p


def _friction(t: _Table) -> FrictionSection:
    f = FrictionSection(enabled=t.boolean("enabled", True), tau_c=t.number("tau_c", ge=0.0),
                        v_eps=t.number("v_eps", 1.0, gt=0.0), b=t.number("b", 0.0, ge=0.0))
    t.finish()
    return f


_PHYSICAL = ("J1", "J2", "b1", "b2")
_GAINS = ("a4", "a3", "a2", "a1")


def _feedforward(t: _Table | None) -> FeedForwardSection:
    if t is None:
        return FeedForwardSection()
    enabled = t.boolean("enabled", True)
    reference = t.string("reference", "load", choices=FF_REFERENCES)
    phys = [k for k in _PHYSICAL if t.has(k)]
    gains = [k for k in _GAINS if t.has(k)]
    if phys and gains:
        t.fail(gains[0], f"give either the physical model ({', '.join(_PHYSICAL)}, k) or the "
                         f"gains ({', '.join(_GAINS)}, k), not both ({phys[0]} is given too)")
    if phys:
        J1 = t.number("J1", gt=0.0)
        J2 = t.number("J2", gt=0.0)
        b1 = t.number("b1", ge=0.0)
        b2 = t.number("b2", ge=0.0)
        k = t.number("k", gt=0.0)
        t.finish()
        return FeedForwardSection(enabled, reference, "physical", J1=J1, J2=J2, b1=b1, b2=b2, k=k)
    if gains:
        a = [t.number(name, 0.0) for name in _GAINS]
        k = t.number("k", 1.0, gt=0.0)
        if reference == "motor":
            t.fail("reference", "\"motor\" needs the physical model (J1, J2, b1, b2, k) for "
                                "the motor-side shift; with gains use \"load\"")
        t.finish()
        return FeedForwardSection(enabled, reference, "gains", a4=a[0], a3=a[1], a2=a[2],
                                  a1=a[3], k=k)
    if t.has("k"):
        t.number("k", gt=0.0)
    if enabled:
        t.fail("", "enabled, but neither the physical model (J1, J2, b1, b2, k) nor the gains "
                   "(a4, a3, a2, a1, k) are given")
    if reference == "motor":
        t.fail("reference", "\"motor\" needs the physical model (J1, J2, b1, b2, k)")
    t.finish()
    return FeedForwardSection(False, reference, "none")


def _limits(t: _Table) -> LimitsSection:
    lo = t.number("position_min_rad")
    hi = t.number("position_max_rad")
    if not hi > lo:
        t.fail("position_max_rad", f"must be > position_min_rad ({lo:g}), got {hi:g}")
    lim = LimitsSection(
        position_min_rad=lo, position_max_rad=hi,
        velocity_rad_s=t.number("velocity_rad_s", gt=0.0),
        acceleration_rad_s2=t.number("acceleration_rad_s2", gt=0.0),
        torque_nm=t.number("torque_nm", gt=0.0),
        following_error_rad=t.number("following_error_rad", gt=0.0),
        jerk_rad_s3=t.number("jerk_rad_s3", math.inf, gt=0.0, allow_inf=True),
        torque_saturation_s=t.number("torque_saturation_s", 0.1, gt=0.0),
    )
    t.finish()
    return lim


def _object_ref(t: _Table, key: str, v: Any) -> str | int:
    if isinstance(v, bool) or not isinstance(v, (int, str)) or (isinstance(v, int) and
                                                                  not 0 < v <= 0xFFFF):
        t.fail(key, f"expected an object index (0x6071), \"index:sub\" or an EDS name, got "
                    f"{_tname(v)} {v!r}")
    return v


def _sdo(t: _Table) -> tuple[SdoWrite, ...]:
    raw = t.raw("sdo", False)
    if raw is None:
        return ()
    if not isinstance(raw, list):
        t.fail("sdo", "expected [[axes.sdo]] tables (index, subindex, value)")
    out = []
    for i, item in enumerate(raw):
        w = _Table(item, t.where(f"sdo[{i}]"), t.src, KEYS_SDO)
        index = w.integer("index", ge=1, le=0xFFFF)
        sub = w.integer("subindex", 0, ge=0, le=0xFF)
        value = w.raw("value", True)
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            w.fail("value", f"expected a number or a string, got {_tname(value)} {value!r}")
        w.finish()
        out.append(SdoWrite(index, sub, value, w.path))
    return tuple(out)


def _pdo(t: _Table | None) -> PdoSection | None:
    if t is None:
        return None
    kinds: dict[str, tuple[PdoChannel, ...]] = {}
    for kind in KEYS_PDO:
        raw = t.raw(kind, False) or []
        if not isinstance(raw, list):
            t.fail(kind, f"expected [[{t.path}.{kind}]] tables")
        chans = []
        for i, item in enumerate(raw):
            c = _Table(item, t.where(f"{kind}[{i}]"), t.src, KEYS_PDO_CHANNEL)
            objs = c.raw("objects", True)
            if not isinstance(objs, list) or not objs:
                c.fail("objects", "expected a non-empty list of objects (\"0x6040\", "
                                  "\"0x60C1:1\" or EDS names)")
            refs = tuple(_object_ref(c, f"objects[{j}]", v) for j, v in enumerate(objs))
            cob: int | None = None
            raw_cob = c.raw("cob_id", False)
            if raw_cob is not None and raw_cob != "auto":
                cob = c.integer("cob_id", ge=0x81, le=0x7FF)
            tx = c.integer("transmission", 1, ge=0, le=255)
            if kind == "tpdo" and not 1 <= tx <= 240:
                c.fail("transmission", f"servo-rt reads TPDOs synchronously: 1..240 "
                                       f"(every n-th SYNC), got {tx}")
            if kind == "rpdo" and 240 < tx < 254:
                c.fail("transmission", f"must be 0..240, 254 or 255, got {tx}")
            c.finish()
            chans.append(PdoChannel(refs, cob, tx, c.path))
        kinds[kind] = tuple(chans)
    t.finish()
    if not kinds["rpdo"] or not kinds["tpdo"]:
        t.fail("", "give both [[...pdo.rpdo]] and [[...pdo.tpdo]] (or leave [axes.pdo] out)")
    return PdoSection(kinds["rpdo"], kinds["tpdo"])


def _axis(t: _Table) -> AxisSection:
    name = t.string("name")
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        t.fail("name", f"must be a non-empty name of letters, digits, '-' and '_'; got {name!r}")
    node_id = t.integer("node_id", ge=1, le=127)
    mode = t.string("mode", choices=MODES)
    side = t.string("side", choices=SIDES)
    gear = t.number("gear_ratio", gt=0.0)
    rated = t.number("rated_torque_nm", 0.0, ge=0.0)
    hb = t.number("heartbeat_timeout_s", 0.1, gt=0.0)
    sync_to = t.number("sync_timeout_s", 0.0, ge=0.0, le=60.0)
    bus = t.string("bus", "")
    group = t.integer("fault_group", 0, ge=0, le=1000)
    enc = _encoder(t.table("encoder", known=KEYS_ENCODER))  # type: ignore[arg-type]
    pid_t = t.table("pid", required=mode == "cst", known=KEYS_PID)
    if mode != "cst" and pid_t is not None:
        t.fail("pid", f"not used in mode {mode} (the drive closes the loops); remove it")
    pid = _pid(pid_t) if pid_t is not None else None
    fric_t = t.table("friction", required=False, known=KEYS_FRICTION)
    if mode != "cst" and fric_t is not None:
        t.fail("friction", f"not used in mode {mode} (the drive closes the loops); remove it")
    fric = _friction(fric_t) if fric_t is not None else None
    ff = _feedforward(t.table("feedforward", required=False, known=KEYS_FEEDFORWARD))
    lim = _limits(t.table("limits", known=KEYS_LIMITS))  # type: ignore[arg-type]
    eds = t.string("eds", "")
    if eds and not Path(eds).is_absolute():       # relative to the configuration file
        eds = str(Path(t.src).parent / eds) if t.src not in ("config", "") else eds
    sdo = _sdo(t)
    pdo = _pdo(t.table("pdo", required=False, known=KEYS_PDO))
    csv_gain = t.number("csv_position_gain_per_s", 30.0, ge=0.0, le=1e4)
    t.finish()
    return AxisSection(name, node_id, mode, side, gear, enc, pid, ff, lim, rated, hb, sync_to,
                       bus, group, eds, sdo, pdo, csv_gain, fric)


def _control(t: _Table | None) -> ControlSection:
    d = ControlSection()
    if t is None:
        return d
    sock = t.string("socket", d.socket)
    if not sock:
        t.fail("socket", "must be a path")
    if len(sock.encode()) > 107:
        t.fail("socket", f"path longer than a Unix socket allows (107 bytes): {sock!r}")
    mode = t.integer("mode", d.mode, ge=0, le=0o777)
    if mode & 0o007:
        t.fail("mode", f"must give others no access (like 0o660), got 0o{mode:o}")
    if mode & 0o600 != 0o600:
        t.fail("mode", f"must let the owner read and write (0o6xx), got 0o{mode:o}")
    s = ControlSection(socket=sock, mode=mode, group=t.string("group", d.group),
                       max_line_bytes=t.integer("max_line_bytes", d.max_line_bytes, ge=1024,
                                                le=64 << 20),
                       max_clients=t.integer("max_clients", d.max_clients, ge=1, le=1024),
                       allow_users=_ids(t, "allow_users", "user"),
                       allow_groups=_ids(t, "allow_groups", "group"))
    t.finish()
    return s


def _ids(t: _Table, key: str, kind: str) -> tuple[int, ...]:
    """A list of user (group) names or numeric ids as ids; an unknown name is an error."""
    import grp
    import pwd

    v = t.raw(key, False)
    if v is None:
        return ()
    if not isinstance(v, list):
        t.fail(key, f"expected a list of {kind} names or ids, got {_tname(v)} {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, int) and not isinstance(x, bool) and x >= 0:
            out.append(x)
        elif isinstance(x, str) and x:
            try:
                out.append(pwd.getpwnam(x).pw_uid if kind == "user" else grp.getgrnam(x).gr_gid)
            except KeyError:
                t.fail(f"{key}[{i}]", f"no {kind} {x!r} on this machine")
        else:
            t.fail(f"{key}[{i}]", f"expected a {kind} name or an id >= 0, got {_tname(x)} {x!r}")
    return tuple(out)


def _telemetry(t: _Table | None) -> TelemetrySection:
    d = TelemetrySection()
    if t is None:
        return d
    f = t.string("file", d.file)
    if f and Path(f).suffix not in (".npz", ".csv"):
        t.fail("file", f"must end in .npz or .csv, got {f!r}")
    s = TelemetrySection(file=f, decimation=t.integer("decimation", d.decimation, ge=1, le=1 << 20),
                         ring_s=t.number("ring_s", d.ring_s, gt=0.0, le=3600.0))
    t.finish()
    return s


def parse_config(data: Mapping[str, Any], source: str = "config") -> DaemonConfig:
    """Check a decoded TOML document; ``source`` (the file name) starts every error message."""
    top = _Table(data, "", source, KEYS_TOP)
    buses = _buses(top)
    loop = _loop(top.table("loop", required=False, known=KEYS_LOOP))
    raw_axes = top.raw("axes", True)
    if not isinstance(raw_axes, list) or not raw_axes:
        top.fail("axes", "expected one or more [[axes]] tables")
    axes = tuple(_axis(_Table(a, f"axes[{i}]", source, KEYS_AXIS))
                 for i, a in enumerate(raw_axes))
    seen_names: dict[str, int] = {}
    seen_ids: dict[tuple[str, int], int] = {}
    bus_names = [b.name for b in buses]
    for i, ax in enumerate(axes):
        if ax.name in seen_names:
            raise InputError(f"{source}: axes[{i}].name: {ax.name!r} is already axes"
                             f"[{seen_names[ax.name]}]'s name")
        if ax.bus and ax.bus not in bus_names:
            raise InputError(f"{source}: axes[{i}].bus: no bus named {ax.bus!r}"
                             f"{did_you_mean(ax.bus, bus_names)} (buses: "
                             f"{', '.join(bus_names)})")
        on = ax.bus or bus_names[0]
        if (on, ax.node_id) in seen_ids:
            raise InputError(f"{source}: axes[{i}].node_id: {ax.node_id} is already axes"
                             f"[{seen_ids[(on, ax.node_id)]}]'s node-ID on bus {on!r}")
        seen_names[ax.name] = i
        seen_ids[(on, ax.node_id)] = i
    from servo_rt.cia402.layout import check_axis

    for i, ax in enumerate(axes):                 # against its EDS, before anything is sent
        check_axis(ax, f"{source}: axes[{i}]", loop.period_s)
    control = _control(top.table("control", required=False, known=KEYS_CONTROL))
    telemetry = _telemetry(top.table("telemetry", required=False,
                                          known=KEYS_TELEMETRY))
    top.finish()
    check_memory(f"{source}: telemetry.ring_s", telemetry.ring_s / loop.period_s,
                 RING_SAMPLE_BYTES, "ring samples",
                 hint=f"a shorter ring_s than {telemetry.ring_s:g} s")
    cfg = DaemonConfig(source, buses, loop, axes, control, telemetry)
    from servo_rt.bus.plan import check_buses

    check_buses(cfg)
    return cfg


def _buses(top: _Table) -> tuple[BusSection, ...]:
    """[bus] (one bus) or [[buses]] (several, each with a name), not both."""
    one, many = top.has("bus"), top.has("buses")
    if one and many:
        top.fail("buses", "give [bus] (one bus) or [[buses]] (several), not both")
    if not many:
        return (_bus(top.table("bus", known=KEYS_BUS)),)  # type: ignore[arg-type]
    raw = top.raw("buses", True)
    if not isinstance(raw, list) or not raw:
        top.fail("buses", "expected one or more [[buses]] tables")
    out = []
    for i, b in enumerate(raw):
        t = _Table(b, f"buses[{i}]", top.src, KEYS_BUS)
        if not t.has("name"):
            t.fail("name", "missing (required with [[buses]]: what the axes' bus = refers to)")
        out.append(_bus(t))
    names = [b.name for b in out]
    for i, n in enumerate(names):
        if n in names[:i]:
            top.fail(f"buses[{i}].name", f"{n!r} is already buses[{names.index(n)}]'s name")
    return tuple(out)


def load_config(path: str | Path) -> DaemonConfig:
    """Read and check a configuration file; InputError names the file and key."""
    src = str(path)
    text = read_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{src}: invalid TOML: {exc}") from None
    return parse_config(data, src)


def example_config_path() -> Path:
    """The example configuration for the simulated drive shipped with the package."""
    return Path(__file__).resolve().parent.parent / "data" / "axis-sim.toml"
