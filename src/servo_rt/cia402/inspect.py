"""``servo-rt drive inspect``: what a device is, what it supports, whether servo-rt's PDO
layout fits it, and an ``[[axes]]`` configuration to start from.

From its EDS/DCF alone, or, with a live node, from its answers by SDO (0x1000, 0x1018,
0x1008, 0x6502, the scaling objects, and whether each object servo-rt needs exists: an
SDO abort 0x06020000 / 0x06090011 says it does not).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from servo_rt.canopen.description import MODE_BITS, DriveDescription
from servo_rt.cia402 import objects as o
from servo_rt.cia402.layout import RPDO_NEEDS, TPDO1_NEEDS, axis_plan
from servo_rt.errors import InputError

#: the objects servo-rt uses, and what for
NEEDED: tuple[tuple[int, int, str], ...] = (
    (o.DEVICE_TYPE, 0, "checked at boot (profile 402)"),
    (o.PRODUCER_HEARTBEAT, 0, "heartbeat watched by the daemon"),
    (o.COMM_CYCLE_PERIOD, 0, "the SYNC period"),
    (o.SYNC_OVERFLOW, 0, "SYNC counter (lost SYNCs seen by the drive)"),
    (o.CONTROLWORD, 0, "RPDO1, every mode"),
    (o.STATUSWORD, 0, "TPDO1, every mode"),
    (o.MODES_OF_OPERATION, 0, "mode set at boot"),
    (o.MODES_DISPLAY, 0, "mode confirmed at boot"),
    (o.POSITION_ACTUAL, 0, "TPDO1, every mode"),
    (o.VELOCITY_ACTUAL, 0, "TPDO (telemetry)"),
    (o.TORQUE_ACTUAL, 0, "TPDO (telemetry)"),
    (o.TARGET_TORQUE, 0, "CST"),
    (o.TARGET_POSITION, 0, "CSP"),
    (o.TARGET_VELOCITY, 0, "CSV"),
    (o.TORQUE_OFFSET, 0, "feed-forward in CSP/CSV/IP"),
    (o.VELOCITY_OFFSET, 0, "reference velocity in CSP"),
    (o.IP_DATA, 1, "IP"),
    (o.IP_PERIOD, 1, "interpolation period, cyclic modes"),
    (o.ENCODER_RESOLUTION, 1, "scaling (else the configuration's)"),
    (o.GEAR_RATIO, 1, "scaling (else the configuration's)"),
    (o.MOTOR_RATED_TORQUE, 0, "scaling of torques (else rated_torque_nm)"),
    (o.SUPPORTED_MODES, 0, "which modes"),
)
MODE_PREFERENCE = ("cst", "csp", "csv", "ip")

Reader = Callable[[int, int], "int | float | str | None"]   # live SDO read; None: no object


@dataclass
class Report:
    eds: str
    name: str
    vendor: str
    device_type: int | None
    identity: dict[str, int] = field(default_factory=dict)
    modes: tuple[str, ...] | None = None
    has: dict[tuple[int, int], bool] = field(default_factory=dict)
    layouts: dict[str, str] = field(default_factory=dict)       # mode -> plan or why not
    counts_per_rev: int | None = None
    gear: tuple[int, int] | None = None
    rated_mnm: int | None = None
    live: bool = False
    node_id: int = 1

    @property
    def usable_modes(self) -> list[str]:
        return [m for m in MODE_PREFERENCE if not self.layouts.get(m, "-").startswith("-")]


def _value(desc: DriveDescription, read: Reader | None, index: int, sub: int) -> object:
    if read is not None:
        return read(index, sub)
    info = desc.info(index, sub)
    return info.default if info is not None else None


def inspect(desc: DriveDescription, node_id: int, read: Reader | None = None) -> Report:
    """The report: from the EDS, or (``read``) the node's own answers."""
    def v(index: int, sub: int = 0) -> object:
        return _value(desc, read, index, sub)

    dt = v(o.DEVICE_TYPE)
    name = v(o.DEVICE_NAME)
    r = Report(desc.path, str(name) if isinstance(name, str) and name else desc.name,
               desc.vendor, dt if isinstance(dt, int) else None, live=read is not None,
               node_id=node_id)
    for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
        x = v(o.IDENTITY, sub)
        if isinstance(x, int):
            r.identity[key] = x
    modes = v(o.SUPPORTED_MODES)
    if isinstance(modes, int):
        r.modes = tuple(n for bit, n in MODE_BITS.items() if modes >> bit & 1)
    for index, sub, _ in NEEDED:
        r.has[(index, sub)] = desc.has(index, sub) if read is None else read(index, sub) is not None
    enc = (v(o.ENCODER_RESOLUTION, 1), v(o.ENCODER_RESOLUTION, 2))
    if all(isinstance(x, int) and x > 0 for x in enc) and enc[0] % enc[1] == 0:  # type: ignore[operator]
        r.counts_per_rev = enc[0] // enc[1]  # type: ignore[operator]
    gear = (v(o.GEAR_RATIO, 1), v(o.GEAR_RATIO, 2))
    if all(isinstance(x, int) and x > 0 for x in gear):
        r.gear = gear  # type: ignore[assignment]
    rated = v(o.MOTOR_RATED_TORQUE)
    r.rated_mnm = rated if isinstance(rated, int) and rated > 0 else None
    for mode in MODE_PREFERENCE:
        r.layouts[mode] = _layout(desc, r, mode)
    return r


def _layout(desc: DriveDescription, r: Report, mode: str) -> str:
    """The PDO layout servo-rt would map in this mode, or '- why not'."""
    if r.modes is not None and mode not in r.modes:
        return "- not in 0x6502"
    needs, _ = RPDO_NEEDS[mode]
    missing = [f"0x{i:04X}:{s}" for i, s in needs + TPDO1_NEEDS if not r.has.get((i, s),
                                                                              desc.has(i, s))]
    if missing:
        return f"- needs {', '.join(missing)}"
    try:
        plan = axis_plan(_probe_axis(mode, r.node_id), desc, f"mode {mode}")
    except InputError as exc:
        return f"- {exc}"
    parts = [f"{k}{n} " + "+".join(f"0x{i:04X}" + (f":{s}" if s else "") for i, s in p.objects)
             + f" ({8 * p.size} bit)"
             for k, ps in (("RPDO", plan.rpdos), ("TPDO", plan.tpdos)) for n, p in enumerate(ps, 1)]
    return "; ".join(parts)


def _probe_axis(mode: str, node_id: int):  # type: ignore[no-untyped-def]
    """A minimal axis of this mode (for the layout only)."""
    from servo_rt.daemon.config import (
        AxisSection,
        EncoderSection,
        FeedForwardSection,
        LimitsSection,
    )

    lim = LimitsSection(-1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    return AxisSection("probe", node_id, mode, "motor", 1.0, EncoderSection(65536), None,
                       FeedForwardSection(), lim)


def text(r: Report) -> str:
    via = f"node {r.node_id} by SDO, typed by " if r.live else ""
    lines = [f"device:          {r.name}" + (f" ({r.vendor})" if r.vendor else ""),
             f"source:          {via}{r.eds}"]
    if r.device_type is not None:
        prof = r.device_type & 0xFFFF
        lines.append(f"device type:     0x{r.device_type:08X} (profile {prof}"
                     f"{', a CiA 402 drive' if prof == 402 else ', NOT a CiA 402 drive'})")
    else:
        lines.append("device type:     no 0x1000")
    if r.identity:
        lines.append("identity 0x1018: " + ", ".join(f"{k} 0x{v:08X}" for k, v in
                                                      r.identity.items()))
    lines.append("modes 0x6502:    " + (", ".join(r.modes) if r.modes is not None
                                       else "no 0x6502 (not announced)"))
    lines.append("objects servo-rt uses:")
    for index, sub, why in NEEDED:
        lines.append(f"  {'yes' if r.has[(index, sub)] else 'no '}  0x{index:04X}:{sub}  {why}")
    lines.append("PDO layout per mode:")
    for mode in MODE_PREFERENCE:
        lay = r.layouts[mode]
        lines.append(f"  {mode:<4} " + (f"fits: {lay}" if not lay.startswith("-")
                                        else f"no: {lay[2:]}"))
    return "\n".join(lines)


def toml_block(r: Report, interface: str | None, channel: str | None, bitrate: int | None,
               name: str = "axis1") -> str:
    """A configuration to start from (``servo-rt run --config`` accepts it as is): [bus],
    [control] and the [[axes]] block, with every value taken from the device where it has
    it, and 'CHECK' where it is a guess."""
    modes = r.usable_modes
    if not modes:
        raise InputError(f"{r.eds}: servo-rt can drive this device in none of "
                         f"{', '.join(MODE_PREFERENCE)} (see the layout lines)")
    mode = modes[0]
    cpr = r.counts_per_rev or 65536
    gear = r.gear[0] / r.gear[1] if r.gear else 1.0
    rated = r.rated_mnm / 1000.0 if r.rated_mnm else 1.0
    q_lim = 100.0 * 2 * math.pi
    head = f"# servo-rt configuration from `servo-rt drive inspect` ({r.name}); values marked"
    out = [head + " CHECK are guesses",
           "[bus]",
           f'interface = "{interface or "socketcan"}"',
           f'channel = "{channel or "can0"}"',
           f"bitrate = {bitrate or 1000000}",
           "",
           "[control]",
           f'socket = "/tmp/servo-rt-{name}.sock"',
           ""]
    if interface == "udp_multicast":   # never a real drive: the simulated one, as axis-sim.toml
        loop = "[loop]                          # udp_multicast: the simulated drive (axis-sim.toml)"
        out += [loop, 'overrun = "catch-up"', "overrun_fault_after = 200",
                "feedback_timeout_ticks = 20", "tpdo_wait = 0.9", ""]
    out += [
           "[[axes]]",
           f'name = "{name}"',
           f"node_id = {r.node_id}",
           f'eds = "{r.eds}"',
           f'mode = "{mode}"' + ("" if len(modes) == 1 else
                                 f"                # also possible: {', '.join(modes[1:])}"),
           'side = "motor"',
           f"gear_ratio = {gear!r}" + ("" if r.gear else "              # CHECK: no 0x6091"),
           f"rated_torque_nm = {rated!r}" + ("" if r.rated_mnm else "        # CHECK: no 0x6076"),
           "",
           "[axes.encoder]",
           f"counts_per_rev = {cpr}" + ("" if r.counts_per_rev else "      # CHECK: no 0x608F"),
           'side = "motor"',
           ""]
    if mode == "cst":
        out += ["[axes.pid]                      # CHECK: tune on the axis (servo-rt tune)",
                f"kp = {0.05 * rated!r}", "ki = 0.0", f"kd = {0.0005 * rated!r}",
                "d_tau = 0.0005", f"i_limit = {0.1 * rated!r}", ""]
    out += ["[axes.limits]                   # CHECK: motor side, the machine's own limits",
            f"position_min_rad = {-q_lim!r}", f"position_max_rad = {q_lim!r}",
            "velocity_rad_s = 100.0", "acceleration_rad_s2 = 1000.0",
            f"torque_nm = {rated!r}", "following_error_rad = 6.0", ""]
    return "\n".join(out)


def live_reader(master) -> Reader:  # type: ignore[no-untyped-def]
    """SDO reads of a live node; None where the node has no such object (its abort says so)."""
    from servo_rt.canopen.master import SdoAbortError

    missing = (0x06020000, 0x06090011)

    def read(index: int, sub: int) -> int | float | str | None:
        if master.node.object_dictionary.get_variable(index, sub) is None:
            return None           # not typed by the EDS: not asked
        try:
            return master.read(index, sub)  # type: ignore[no-any-return]
        except SdoAbortError as exc:
            if exc.code in missing:
                return None
            raise
    return read


__all__ = ["NEEDED", "Report", "inspect", "live_reader", "text", "toml_block"]
