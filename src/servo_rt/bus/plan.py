"""Does the cyclic traffic of every bus fit in the period? And if not, what would.

Per bus: one SYNC per cycle (the bus's own producer; all SYNCs of a cycle come from the same
tick of the servo thread), and per axis on it the frames of its PDO plan (RPDO1 controlword +
target torque; TPDO1 statusword + position, TPDO2 velocity + torque, TPDO3 link data every
n-th SYNC), with worst-case bit stuffing (servo_rt.bus.load). At 1 Mbit/s a 0.5 ms cycle
carries 500 bits; one axis needs about 270, so a 6-axis arm at 2 kHz needs several buses.

:func:`check_buses` refuses a configuration whose bus does not fit, and the message says by
how many bits, an assignment of the axes to buses that fits (as many axes per bus as fit,
in the configured order, at that bus's bitrate) and the shortest period at which the
configured assignment fits.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from servo_rt.bus.load import CyclicFrame, compute_bus_load
from servo_rt.errors import InputError

if TYPE_CHECKING:
    from servo_rt.daemon.config import AxisSection, DaemonConfig

DEFAULT_BITRATE = 1_000_000     # bit/s, when a bus does not give one (CiA 301: 1 Mbit/s)
MAX_LOAD = 1.0                  # fraction of the cycle the cyclic traffic may take
LINK_EVERY = 2                  # TPDO3 (link data) every 2nd SYNC, as the drive is set up


def axis_frames(ax: AxisSection, link_every: int = LINK_EVERY) -> list[CyclicFrame]:
    """The cyclic frames of one axis (its PDO plan, without the bus's SYNC)."""
    from servo_rt.canopen.description import load
    from servo_rt.cia402.layout import axis_plan

    plan = axis_plan(ax, load(ax.eds, ax.node_id), f"axes[{ax.name}]", link_every)
    return [CyclicFrame(f"{ax.name}.{f.name}", f.dlc, f.every, f.extended)
            for f in plan.frames(False) if f.name != "SYNC"]


def bits_per_cycle(axes: Sequence[AxisSection], sync_counter: bool = True) -> float:
    frames = [CyclicFrame("SYNC", 1 if sync_counter else 0)]
    for ax in axes:
        frames += axis_frames(ax)
    return compute_bus_load(frames, DEFAULT_BITRATE, 1.0).bits_mean


@dataclass(frozen=True)
class BusFit:
    name: str
    axes: tuple[str, ...]
    bits: float                 # mean bits per cycle
    capacity: float             # bits per cycle at the bitrate and the period

    @property
    def load(self) -> float:
        return self.bits / self.capacity


def fits(cfg: DaemonConfig) -> list[BusFit]:
    """The load of each configured bus at the configured period."""
    out = []
    for b in cfg.buses:
        axes = [ax for ax in cfg.axes if cfg.bus_of(ax).name == b.name]
        cap = (b.bitrate or DEFAULT_BITRATE) * cfg.loop.period_s
        out.append(BusFit(b.name, tuple(ax.name for ax in axes), bits_per_cycle(axes), cap))
    return out


def propose(axes: Sequence[AxisSection], bitrate: int, period_s: float) -> list[list[str]]:
    """Axes to buses, in order, as many per bus as fit (one bus per axis at least)."""
    cap = bitrate * period_s * MAX_LOAD
    groups: list[list[AxisSection]] = [[]]
    for ax in axes:
        if groups[-1] and bits_per_cycle([*groups[-1], ax]) > cap:
            groups.append([])
        groups[-1].append(ax)
    return [[ax.name for ax in g] for g in groups]


def check_buses(cfg: DaemonConfig) -> list[BusFit]:
    """InputError for the first bus whose cyclic traffic does not fit (see the module)."""
    result = fits(cfg)
    for i, f in enumerate(result):
        if f.load <= MAX_LOAD:
            continue
        b = cfg.buses[i]
        rate = b.bitrate or DEFAULT_BITRATE
        axes = [ax for ax in cfg.axes if cfg.bus_of(ax).name == b.name]
        groups = propose(cfg.axes, rate, cfg.loop.period_s)
        fit_one = any(bits_per_cycle([ax]) > rate * cfg.loop.period_s * MAX_LOAD
                      for ax in cfg.axes)
        assignment = "; ".join(f"bus {k + 1}: {', '.join(g)}" for k, g in enumerate(groups))
        shortest = max(bits_per_cycle([a for a in cfg.axes if cfg.bus_of(a).name == bb.name])
                       / ((bb.bitrate or DEFAULT_BITRATE) * MAX_LOAD) for bb in cfg.buses)
        where = "bus" if len(cfg.buses) == 1 else f"buses[{i}] ({b.name!r})"
        hint = ("no assignment fits: one axis alone needs more than a cycle"
                if fit_one else f"{len(groups)} buses at {rate} bit/s would fit: {assignment}")
        raise InputError(
            f"{cfg.source}: {where}: the cyclic traffic of {len(axes)} axes "
            f"({', '.join(f.axes)}) needs {f.bits:.0f} bit per cycle, {f.bits - f.capacity:.0f} "
            f"more than a {cfg.loop.period_s * 1e6:g} us cycle at {rate} bit/s carries "
            f"({f.capacity:.0f}; worst-case bit stuffing). {hint[0].upper() + hint[1:]}; or "
            f"keep this assignment with a period of at least "
            f"{math.ceil(shortest * 1e6):g} us")
    return result


__all__ = ["BusFit", "axis_frames", "bits_per_cycle", "check_buses", "fits", "propose"]
