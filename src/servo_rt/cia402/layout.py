"""The one layer that decides an axis' PDO layout and boot writes from its EDS and mode.

From the drive's device file (:class:`~servo_rt.canopen.description.DriveDescription`), the
axis' mode and its ``[axes.pdo]`` / ``[[axes.sdo]]`` configuration: the :class:`PdoPlan`
(which objects in which RPDO/TPDO, their types and COB-IDs) that the master maps by SDO and
the C exchange packs and decodes, and the typed SDO writes. Everything is checked against the
EDS before anything is sent: the object exists, is PDO-mappable, has the access the PDO
direction needs, a PDO holds at most 64 bits, the device has that many PDOs.

Without ``[axes.pdo]``, the bundled simulated drive in CST gets exactly
:func:`~servo_rt.canopen.master.default_plan` (its link data in TPDO3 included); any other
device gets the objects its mode needs, packed in order into as few PDOs as fit:
RPDOs controlword + the mode's target (0x6071 CST, 0x607A CSP, 0x60FF CSV, 0x60C1:1 IP) +
torque offset 0x60B2 and, in CSP, velocity offset 0x60B1 where the EDS has them; TPDOs
statusword + position (TPDO1, the freshness of a cycle) + torque 0x6077, and velocity 0x606C
when the RPDOs take one frame (SYNC + two 8-byte + two 4-byte frames do not fit a 0.5 ms
cycle at 1 Mbit/s with worst-case stuffing: 525 of 500 bit).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from servo_rt.canopen.description import DriveDescription, ObjectInfo, load
from servo_rt.canopen.master import MAPPABLE, PdoPlan, PdoSpec, default_plan
from servo_rt.canopen.od import INT_RANGE, DataType
from servo_rt.cia402 import objects as o
from servo_rt.errors import InputError

if TYPE_CHECKING:
    from servo_rt.daemon.config import AxisSection, PdoChannel

MAX_PDOS = 4            # the C exchange takes up to 4 RPDOs and 4 TPDOs per axis
LINK_EVERY = 2          # the simulated drive's link data (TPDO3) every 2nd SYNC

Ref = tuple[int, int]

#: per mode: the RPDO objects it needs, then those sent where the EDS has them
RPDO_NEEDS: dict[str, tuple[tuple[Ref, ...], tuple[Ref, ...]]] = {
    "cst": (((o.CONTROLWORD, 0), (o.TARGET_TORQUE, 0)), ()),
    "csp": (((o.CONTROLWORD, 0), (o.TARGET_POSITION, 0)),
            ((o.TORQUE_OFFSET, 0), (o.VELOCITY_OFFSET, 0))),
    "csv": (((o.CONTROLWORD, 0), (o.TARGET_VELOCITY, 0)), ((o.TORQUE_OFFSET, 0),)),
    "ip": (((o.CONTROLWORD, 0), (o.IP_DATA, 1)), ((o.TORQUE_OFFSET, 0),)),
}
TPDO1_NEEDS: tuple[Ref, ...] = ((o.STATUSWORD, 0), (o.POSITION_ACTUAL, 0))
TPDO_OPTIONAL: tuple[Ref, ...] = ((o.TORQUE_ACTUAL, 0), (o.VELOCITY_ACTUAL, 0))


@dataclass(frozen=True)
class AxisDrive:
    """What boot needs of an axis' device: its description, PDO plan, typed SDO writes."""

    desc: DriveDescription
    plan: PdoPlan
    writes: tuple[tuple[ObjectInfo, float | str], ...]
    ip_period: tuple[int, int] | None      # 0x60C2 (value, index) to write, None: not there


def ip_period(period_s: float) -> tuple[int, int]:
    """0x60C2 for a period: (value 0..255, index -128..63) with value * 10^index = period,
    the largest index that is exact (0.5 ms -> (5, -4), 1 ms -> (1, -3))."""
    for index in range(2, -10, -1):
        value = period_s / 10.0 ** index
        if abs(value - round(value)) < 1e-6 * max(1.0, value) and 1 <= round(value) <= 255:
            return round(value), index
    raise InputError(f"period {period_s:g} s cannot be written as 0x60C2 (value * 10^index)")


def _check_mappable(info: ObjectInfo, kind: str, where: str) -> DataType:
    if not info.pdo_mappable:
        raise InputError(f"{where}: {info.label} is not PDO-mappable in the EDS")
    if info.dtype is None or info.bits == 0 or info.dtype == DataType.VISIBLE_STRING:
        raise InputError(f"{where}: {info.label} has a data type servo-rt cannot map")
    if kind == "rpdo" and not info.writable:
        raise InputError(f"{where}: {info.label} is {info.access} in the EDS: an RPDO writes it")
    if kind == "tpdo" and not info.readable:
        raise InputError(f"{where}: {info.label} is {info.access} in the EDS: a TPDO reads it")
    if kind == "rpdo" and info.dtype == DataType.REAL32:
        raise InputError(f"{where}: {info.label} is REAL32; servo-rt sends integers")
    return info.dtype


def _spec(desc: DriveDescription, kind: str, objs: Sequence[ObjectInfo], where: str,
          every: int = 1, cob_id: int | None = None) -> PdoSpec:
    types = tuple(_check_mappable(i, kind, where) for i in objs)
    bits = sum(i.bits for i in objs)
    if bits > 64:
        raise InputError(f"{where}: {bits} bits mapped ({', '.join(i.label for i in objs)}); "
                         f"a PDO holds 64")
    return PdoSpec(tuple((i.index, i.sub) for i in objs), every, types, cob_id)


def _pack(desc: DriveDescription, kind: str, refs: Iterable[Ref], where: str) -> list[PdoSpec]:
    """The objects in order into as few PDOs as fit (first fit, 64 bits each)."""
    groups: list[list[ObjectInfo]] = []
    for index, sub in refs:
        info = desc.resolve(f"0x{index:04X}:{sub}", where)
        _check_mappable(info, kind, where)
        for g in groups:
            if sum(x.bits for x in g) + info.bits <= 64:
                g.append(info)
                break
        else:
            groups.append([info])
    return [_spec(desc, kind, g, where) for g in groups]


def _configured(desc: DriveDescription, kind: str,
                chans: Sequence[PdoChannel]) -> list[PdoSpec]:
    out = []
    for c in chans:
        objs = [desc.resolve(r, f"{c.where}.objects[{j}]") for j, r in enumerate(c.objects)]
        out.append(_spec(desc, kind, objs, f"{c.where}.objects", c.transmission, c.cob_id))
    return out


def axis_plan(ax: AxisSection, desc: DriveDescription, where: str,
              link_every: int = LINK_EVERY) -> PdoPlan:
    """The axis' PDO plan, checked against its EDS (InputError names the key)."""
    needs, optional = RPDO_NEEDS[ax.mode]
    if ax.pdo is None:
        if desc.bundled and ax.mode == "cst":
            plan = default_plan(o.Mode.CST, link_every)
        else:
            for ref in needs + TPDO1_NEEDS:
                if not desc.has(*ref):
                    raise InputError(f"{where}: mode {ax.mode} needs 0x{ref[0]:04X}:{ref[1]}, "
                                     f"which {desc.path} does not have")
            rpdos = _pack(desc, "rpdo", needs + tuple(r for r in optional if desc.has(*r)),
                          f"{where}.pdo")
            # at most four cyclic frames per axis (a 0.5 ms cycle at 1 Mbit/s carries
            # SYNC + 8 + 8 + 4 bytes, not two more): velocity actual only beside one RPDO
            optional_t = TPDO_OPTIONAL if len(rpdos) == 1 else TPDO_OPTIONAL[:1]
            tpdos = _pack(desc, "tpdo", TPDO1_NEEDS + tuple(r for r in optional_t
                                                            if desc.has(*r)), f"{where}.pdo")
            if desc.bundled and link_every:
                tpdos.append(PdoSpec(((o.LINK_STATE, 1), (o.LINK_STATE, 2)), link_every))
            plan = PdoPlan(tuple(tpdos), tuple(rpdos))
    else:
        plan = PdoPlan(tuple(_configured(desc, "tpdo", ax.pdo.tpdo)),
                       tuple(_configured(desc, "rpdo", ax.pdo.rpdo)))
        mapped = {x for p in plan.rpdos for x in p.objects}
        for ref in needs:
            if ref not in mapped:
                raise InputError(f"{where}.pdo.rpdo: mode {ax.mode} needs "
                                 f"{desc.name_of(*ref)} in an RPDO")
        if not set(TPDO1_NEEDS) <= set(plan.tpdos[0].objects):
            raise InputError(f"{where}.pdo.tpdo[0]: TPDO1 must carry the statusword 0x6041 and "
                             f"the position 0x6064 (each cycle's feedback)")
        if plan.tpdos[0].every != 1:
            raise InputError(f"{where}.pdo.tpdo[0].transmission: TPDO1 is read every SYNC: 1")
    for kind, specs in (("rpdo", plan.rpdos), ("tpdo", plan.tpdos)):
        have = desc.pdo_count(kind)
        if len(specs) > min(have, MAX_PDOS):
            raise InputError(f"{where}.pdo: {len(specs)} {kind.upper()}s wanted; "
                             f"{desc.path} has {have}" + (
                                 f" (servo-rt uses up to {MAX_PDOS})" if have > MAX_PDOS else ""))
    cobs = [p.cob(k, i + 1, ax.node_id) for k, ps in (("rpdo", plan.rpdos), ("tpdo", plan.tpdos))
            for i, p in enumerate(ps)]
    if len(set(cobs)) != len(cobs):
        raise InputError(f"{where}.pdo: two PDOs share a COB-ID ({', '.join(map(hex, cobs))})")
    return plan


def typed_value(info: ObjectInfo, value: float | str, where: str) -> float | str:
    """An SDO value checked against the object's EDS data type and range."""
    if not info.writable:
        raise InputError(f"{where}: {info.label} is {info.access} in the EDS (not writable)")
    t = info.dtype
    if t == DataType.VISIBLE_STRING:
        if not isinstance(value, str):
            raise InputError(f"{where}.value: {info.label} is a string, got {value!r}")
        return value
    if t == DataType.REAL32:
        if isinstance(value, str) or not math.isfinite(value):
            raise InputError(f"{where}.value: {info.label} is REAL32, got {value!r}")
        _in_limits(info, value, where)
        return float(value)
    if t is None or t not in INT_RANGE:
        raise InputError(f"{where}: {info.label} has a data type servo-rt cannot write")
    if not isinstance(value, int):
        raise InputError(f"{where}.value: {info.label} is {t.name}, got {value!r}")
    lo, hi = INT_RANGE[t]
    if not lo <= value <= hi:
        raise InputError(f"{where}.value: {value} is out of {t.name}'s range {lo}..{hi} for "
                         f"{info.label}")
    _in_limits(info, value, where)
    return value


def _in_limits(info: ObjectInfo, value: float, where: str) -> None:
    if (info.low is not None and value < info.low) or (info.high is not None and
                                                        value > info.high):
        lo = "" if info.low is None else f"{info.low:g}"
        hi = "" if info.high is None else f"{info.high:g}"
        raise InputError(f"{where}.value: {value} is outside {lo}..{hi}, the EDS' limits of "
                         f"{info.label}")


def axis_drive(ax: AxisSection, where: str, period_s: float,
               link_every: int = LINK_EVERY) -> AxisDrive:
    """Load the axis' EDS and derive (and check) everything boot sends."""
    desc = load(ax.eds, ax.node_id)
    modes = desc.supported_modes()
    if modes is not None and ax.mode not in modes:
        raise InputError(f"{where}.mode: {ax.mode!r}, but {desc.path} supports "
                         f"{', '.join(modes) or 'no mode'} (0x6502)")
    plan = axis_plan(ax, desc, where, link_every)
    writes = []
    for w in ax.sdo:
        info = desc.info(w.index, w.subindex)
        if info is None:
            raise InputError(f"{w.where}: object 0x{w.index:04X}:{w.subindex} is not in "
                             f"{desc.path}")
        writes.append((info, typed_value(info, w.value, w.where)))
    if not ax.rated_torque_nm and not desc.has(o.MOTOR_RATED_TORQUE):
        raise InputError(f"{where}.rated_torque_nm: {desc.path} has no 0x6076 (motor rated "
                         f"torque): give it in the configuration")
    ipp = ip_period(period_s) if desc.has(o.IP_PERIOD, 1) and desc.has(o.IP_PERIOD, 2) else None
    return AxisDrive(desc, plan, tuple(writes), ipp)


def check_axis(ax: AxisSection, where: str, period_s: float) -> None:
    """Configuration time: everything an axis would send at boot, checked against its EDS."""
    axis_drive(ax, where, period_s)


def mapped_names(plan: PdoPlan) -> set[str]:
    """MAPPABLE names of what a plan carries (for messages and the inspector)."""
    return {MAPPABLE[x][1] for p in plan.rpdos + plan.tpdos for x in p.objects if x in MAPPABLE}


__all__ = ["AxisDrive", "axis_drive", "axis_plan", "check_axis", "ip_period", "typed_value"]
