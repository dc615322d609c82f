"""Input shaping (ZV, ZVD) of a segment table: the classic competitor to smooth planning.

A shaper is a train of impulses (amplitudes A_i summing to 1 at times t_i); the
shaped reference is sum_i A_i * q(t - t_i), i.e. the same move replayed with
delays and weights, which cancels the residual vibration of one mode (ZV) or of
one mode robustly to frequency errors (ZVD, zero derivative).  For a mode with
natural frequency w_n (rad/s) and damping ratio zeta, w_d = w_n sqrt(1 - zeta^2) and
K = exp(-zeta pi / sqrt(1 - zeta^2)):

    ZV : A = [1, K] / (1 + K),            t = [0, pi/w_d]
    ZVD: A = [1, 2K, K^2] / (1 + K)^2,    t = [0, pi/w_d, 2 pi/w_d]

The move gets longer by the last impulse time (half a damped period for ZV, one for
ZVD).  Shaping a piecewise polynomial gives a piecewise polynomial of the same degree
with knots at the union of the shifted knots; the shaped table is exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servo_rt.errors import InputError
from servo_rt.planner.segments import NCOEF, SEGMENT_DTYPE, SegmentTable


@dataclass(frozen=True)
class Shaper:
    name: str
    amplitudes: tuple[float, ...]
    times: tuple[float, ...]  # s

    @property
    def duration(self) -> float:
        """Added move time (s)."""
        return self.times[-1]


def _check_mode(wn: float, zeta: float) -> None:
    if not (math.isfinite(wn) and wn > 0):
        raise InputError(f"shaper: natural frequency must be > 0 rad/s, got {wn!r}")
    if not (math.isfinite(zeta) and 0 <= zeta < 1):
        raise InputError(f"shaper: damping ratio must be in [0, 1), got {zeta!r}")


def zv(wn: float, zeta: float = 0.0) -> Shaper:
    _check_mode(wn, zeta)
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    half = math.pi / (wn * math.sqrt(1 - zeta**2))
    return Shaper("ZV", (1 / (1 + K), K / (1 + K)), (0.0, half))


def zvd(wn: float, zeta: float = 0.0) -> Shaper:
    _check_mode(wn, zeta)
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    half = math.pi / (wn * math.sqrt(1 - zeta**2))
    s = (1 + K) ** 2
    return Shaper("ZVD", (1 / s, 2 * K / s, K * K / s), (0.0, half, 2 * half))


def residual_amplitude(shaper: Shaper, wn: float, zeta: float) -> float:
    """Vibration left by the shaper relative to an unshaped impulse (the percentage
    vibration V(w, zeta) of the input-shaping literature)."""
    wd = wn * math.sqrt(1 - zeta**2)
    tn = shaper.times[-1]
    c = sum(a * math.exp(zeta * wn * (t - tn)) * math.cos(wd * t)
            for a, t in zip(shaper.amplitudes, shaper.times))
    s = sum(a * math.exp(zeta * wn * (t - tn)) * math.sin(wd * t)
            for a, t in zip(shaper.amplitudes, shaper.times))
    return math.hypot(c, s)


def _state_at(table: SegmentTable, t: np.ndarray) -> np.ndarray:
    """States with the start position held (at rest) before the first segment."""
    out = table.evaluate(np.maximum(t, table.t_start))
    before = t < table.t_start
    out[before, 1:] = 0.0
    return out


def shape(table: SegmentTable, shaper: Shaper) -> SegmentTable:
    """The shaped trajectory sum_i A_i q(t - t_i) as an exact segment table."""
    if len(table) == 0:
        raise InputError("shaper: no segments to shape")
    degree = int(table.degree.max())
    knots = np.unique(np.concatenate([table.knots + t for t in shaper.times]))
    # merge knots closer than 1 ns (coinciding shifted knots)
    keep = np.concatenate([[True], np.diff(knots) > 1e-9])
    knots = knots[keep]
    rows = np.zeros(len(knots) - 1, SEGMENT_DTYPE)
    # fit each interval from degree + 1 Chebyshev samples (exact for polynomials of that
    # degree; the sum of shifted pieces is one polynomial on each interval)
    m = degree + 1
    nodes = 0.5 - 0.5 * np.cos(np.pi * (np.arange(m) + 0.5) / m)
    V = np.vander(nodes, m, increasing=True)
    for i in range(len(rows)):
        t0, t1 = knots[i], knots[i + 1]
        T = t1 - t0
        ts = t0 + T * nodes
        q = sum(a * _state_at(table, ts - d)[:, 0] for a, d in zip(shaper.amplitudes,
                                                                   shaper.times))
        # keep the start exact (continuity check of the queue is 1e-9 relative)
        c = np.zeros(NCOEF)
        c[:m] = np.linalg.solve(V, q)
        start = sum(a * _state_at(table, np.array([t0 - d]))[0, 0]
                    for a, d in zip(shaper.amplitudes, shaper.times))
        c[0] = start
        rows[i] = (t0, T, c, degree, i)
    # make every segment start exactly where the previous one ends
    for i in range(1, len(rows)):
        rows[i]["c"][0] = float(np.sum(rows[i - 1]["c"]))
    return SegmentTable(rows)
