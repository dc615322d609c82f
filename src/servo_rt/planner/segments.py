"""The one segment representation shared by the planner and the C core.

A trajectory is a gap-free sequence of polynomial segments.  Segment ``i``
covers ``t0[i] <= t < t0[i] + T[i]`` (seconds) and is a polynomial in the
normalised *forward* time ``x = (t - t0) / T`` in [0, 1]::

    q(t) = sum_k c[i, k] * x**k                       (rad)
    d^n q / dt^n = (d^n/dx^n sum_k c[i, k] x**k) / T**n

(the chain rule for the normalisation).  The paper's ``u`` runs from 1 to 0,
``u = 1 - x``; :func:`from_paper_u` converts.  Coefficients above a
segment's degree are zero; the degree is at most 9.

The rows are a numpy structured array with exactly the memory layout of the C
``srt_segment`` (csrc/segment_cdef.h), so the C core reads them in place.

At a knot the *later* segment's values apply; after the end, the final
position with all derivatives zero (at exactly the end time, the end state).
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from math import comb

import numpy as np

MAX_DEGREE = 9
NCOEF = MAX_DEGREE + 1
CONCAT_FAN_IN = 32    # tables joined per np.concatenate call (see SegmentTable.concat)

SEGMENT_DTYPE = np.dtype(
    [
        ("t0", "<f8"),  # start time, s
        ("T", "<f8"),  # duration, s
        ("c", "<f8", (NCOEF,)),  # coefficients in x = (t - t0)/T, rad
        ("degree", "<i4"),
        ("tag", "<i4"),  # caller's label: index of the waypoint the segment starts at
    ]
)

#: Column order of a state array: position and its first four time derivatives.
STATE_FIELDS = ("q", "v", "a", "j", "s")


@dataclass(frozen=True)
class SegmentTable:
    """An ordered, gap-free list of segments (numpy structured array ``data``)."""

    data: np.ndarray

    def __post_init__(self) -> None:
        if self.data.dtype != SEGMENT_DTYPE or self.data.ndim != 1:
            raise TypeError("SegmentTable needs a 1-D array of SEGMENT_DTYPE")

    # -- construction ------------------------------------------------------
    @staticmethod
    def empty() -> SegmentTable:
        return SegmentTable(np.zeros(0, SEGMENT_DTYPE))

    @staticmethod
    def from_rows(rows: Iterable[tuple[float, float, Sequence[float], int, int]]) -> SegmentTable:
        """Rows of (t0, T, coefficients, degree, tag); missing coefficients are zero."""
        rows = list(rows)
        data = np.zeros(len(rows), SEGMENT_DTYPE)
        for i, (t0, T, c, degree, tag) in enumerate(rows):
            data[i]["t0"] = t0
            data[i]["T"] = T
            data[i]["c"][: len(c)] = c
            data[i]["degree"] = degree
            data[i]["tag"] = tag
        return SegmentTable(data)

    @staticmethod
    def concat(tables: Iterable[SegmentTable]) -> SegmentTable:
        """One table of all segments, in order. Joined CONCAT_FAN_IN at a time: one
        np.concatenate of a few thousand small tables holds the GIL for milliseconds (4 ms
        for 2000 measured), which in the daemon's control thread delays the loop's Python
        bookkeeping by as much."""
        parts = [t.data for t in tables]
        if not parts:
            return SegmentTable.empty()
        while len(parts) > CONCAT_FAN_IN:
            parts = [np.concatenate(parts[i:i + CONCAT_FAN_IN])
                     for i in range(0, len(parts), CONCAT_FAN_IN)]
        return SegmentTable(np.concatenate(parts))

    # -- views ---------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.data.shape[0])

    @property
    def t0(self) -> np.ndarray:
        return self.data["t0"]

    @property
    def T(self) -> np.ndarray:
        return self.data["T"]

    @property
    def coef(self) -> np.ndarray:
        return self.data["c"]

    @property
    def degree(self) -> np.ndarray:
        return self.data["degree"]

    @property
    def t_start(self) -> float:
        return float(self.data["t0"][0])

    @property
    def t_end(self) -> float:
        last = self.data[-1]
        return float(last["t0"] + last["T"])

    @property
    def knots(self) -> np.ndarray:
        """Start times of all segments and the end time (s)."""
        return np.append(self.data["t0"], self.t_end)

    def shifted(self, dt: float) -> SegmentTable:
        data = self.data.copy()
        data["t0"] += dt
        return SegmentTable(data)

    def sample_times(self, dt: float) -> np.ndarray:
        """t = t_start, t_start + dt, ... up to and including t_end (appended if off-grid)."""
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError("dt must be a positive number of seconds")
        span = self.t_end - self.t_start
        n = int(np.floor(span / dt * (1 + 1e-12) + 1e-9)) + 1
        t = self.t_start + dt * np.arange(n)
        if span - (n - 1) * dt > 1e-9 * max(dt, 1.0):
            t = np.append(t, self.t_end)
        else:
            t[-1] = min(t[-1], self.t_end)
        return t

    # -- reference evaluation (numpy; the C core's srt_sample does the same) --
    def evaluate(self, t: np.ndarray | float, order: int = 4) -> np.ndarray:
        """States at times ``t``: array of shape (n, order + 1) with columns q, v, a, j, s.

        Power sums with explicit derivative coefficients: deliberately not the
        Horner scheme of the C core, so that each checks the other.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        d = self.data
        idx = np.clip(np.searchsorted(d["t0"], t, side="right") - 1, 0, len(d) - 1)
        seg = d[idx]
        x = (t - seg["t0"]) / seg["T"]
        after = t > self.t_end
        x = np.where(t >= self.t_end, 1.0, x)  # at and after the end: the end state
        k = np.arange(NCOEF)
        out = np.empty((t.size, order + 1))
        for n in range(order + 1):
            # d^n/dx^n x^k = k!/(k-n)! x^(k-n)
            fall = np.array([np.prod(np.arange(kk - n + 1, kk + 1)) if kk >= n else 0 for kk in k],
                            dtype=float)
            powers = np.where(k >= n, x[:, None] ** np.maximum(k - n, 0), 0.0)
            out[:, n] = (seg["c"] * fall * powers).sum(axis=1) / seg["T"] ** n
        out[after, 1:] = 0.0
        return out

    def end_state(self) -> np.ndarray:
        """q, v, a, j, s at the end of the last segment."""
        return _end(self.data[-1])


def _end(row: np.void) -> np.ndarray:
    c = row["c"]
    T = row["T"]
    k = np.arange(NCOEF)
    out = np.empty(5)
    for n in range(5):
        fall = np.array([comb(kk, n) * np.prod(np.arange(1, n + 1)) if kk >= n else 0 for kk in k],
                        dtype=float)
        out[n] = float((c * fall).sum()) / T**n
    return out


def from_paper_u(coeffs_u: Sequence[float]) -> np.ndarray:
    """Convert coefficients in the paper's u = 1 - x (u: 1 -> 0), lowest first, to x."""
    cu = np.zeros(NCOEF)
    cu[: len(coeffs_u)] = coeffs_u
    cx = np.zeros(NCOEF)
    # p(u) = sum_k cu[k] (1 - x)^k = sum_k cu[k] sum_m C(k, m) (-x)^m
    for kk in range(NCOEF):
        for m in range(kk + 1):
            cx[m] += cu[kk] * comb(kk, m) * (-1) ** m
    return cx
