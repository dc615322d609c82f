"""Bus load of the cyclic traffic at a bitrate, with worst-case bit stuffing.

Frame length of a classical CAN data frame with ``n`` data bytes, counting the bits
from start of frame to the end of the interframe space, worst case of bit stuffing
(Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis",
Real-Time Systems 35, 2007, eq. 2): the 34 (standard ID) or 54 (extended ID) bits that
are subject to stuffing plus the data field can carry one stuff bit every 4 bits
after the first, and 13 bits (CRC delimiter, ACK, EOF, IFS) are never stuffed::

    standard (11-bit):  8n + 47 + floor((34 + 8n - 1) / 4)
    extended (29-bit):  8n + 67 + floor((54 + 8n - 1) / 4)

A frame sent every ``every``-th cycle contributes ``bits / every`` to each cycle
(its transmission type in CANopen terms); the load is the mean over the hyper-period,
the peak is the cycle in which all frames coincide.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from servo_rt.errors import InputError


def frame_bits_worst_case(dlc: int, extended: bool = False) -> int:
    """Bits on the wire of one classical CAN data frame, worst-case stuffing included."""
    if not 0 <= dlc <= 8:
        raise InputError(f"dlc: {dlc} is outside 0..8 for a classical CAN frame")
    n = 8 * dlc
    if extended:
        return n + 67 + (54 + n - 1) // 4
    return n + 47 + (34 + n - 1) // 4


@dataclass(frozen=True)
class CyclicFrame:
    """One frame of the cyclic traffic: a name for messages, its length, how often."""

    name: str
    dlc: int
    every: int = 1  # sent every `every`-th cycle (1 = every cycle)
    extended: bool = False

    @property
    def bits(self) -> int:
        return frame_bits_worst_case(self.dlc, self.extended)


@dataclass(frozen=True)
class BusLoad:
    bitrate: int          # bit/s
    period: float         # s, one cycle
    bits_mean: float      # bits per cycle, averaged over the hyper-period
    bits_peak: int        # bits in the cycle where every frame is sent
    capacity: float       # bits that fit in one cycle at the bitrate

    @property
    def load(self) -> float:
        """Mean fraction of the cycle the cyclic traffic occupies (1.0 = the whole cycle)."""
        return self.bits_mean / self.capacity

    @property
    def peak_load(self) -> float:
        return self.bits_peak / self.capacity


def compute_bus_load(frames: Iterable[CyclicFrame], bitrate: int, period: float) -> BusLoad:
    frames = list(frames)
    if bitrate <= 0:
        raise InputError(f"bitrate: {bitrate} bit/s must be > 0")
    if not period > 0:
        raise InputError(f"period: {period} s must be > 0")
    for f in frames:
        if f.every < 1:
            raise InputError(f"{f.name}: every = {f.every} must be >= 1")
    mean = sum(f.bits / f.every for f in frames)
    peak = sum(f.bits for f in frames)
    return BusLoad(bitrate, period, mean, peak, bitrate * period)


def check_bus_load(
    frames: Iterable[CyclicFrame], bitrate: int, period: float, max_load: float = 1.0
) -> BusLoad:
    """Compute the load and raise :class:`InputError` if it does not fit in ``max_load``
    of the cycle. The message lists the frames and their bit counts."""
    frames = list(frames)
    result = compute_bus_load(frames, bitrate, period)
    if result.load > max_load:
        parts = ", ".join(
            f"{f.name} {f.bits} bit" + (f"/{f.every}" if f.every > 1 else "") for f in frames
        )
        raise InputError(
            f"bus: the cyclic traffic needs {result.bits_mean:.0f} bit per cycle "
            f"({100 * result.load:.1f} % of a {period * 1e6:.0f} us cycle at {bitrate} bit/s, "
            f"limit {100 * max_load:.0f} %; worst-case bit stuffing): {parts}. "
            f"Raise the bitrate, lengthen the period, or send fewer or shorter PDOs."
        )
    return result
