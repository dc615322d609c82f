"""Hermite interpolants in normalised time: the building block of every planner.

``septic(T, start, end)`` is the 7th-degree polynomial in x = (t - t0)/T that
matches q, v, a, j at both ends (the paper's eq. (4), written in forward time
and for any duration).  ``hermite(T, start, end)`` is the general case: m
derivatives (0..m-1) matched at both ends give degree 2m - 1 (m = 5: the
snap-continuous 9th degree).
"""
from __future__ import annotations

from functools import cache
from math import factorial

import numpy as np

from servo_rt.planner.segments import NCOEF


def septic(T: float, q0: float, v0: float, a0: float, j0: float,
           q1: float, v1: float, a1: float, j1: float) -> np.ndarray:
    """Coefficients c0..c7 (padded to NCOEF) in x of the septic from state 0 to state 1."""
    V0, V1 = T * v0, T * v1
    A0, A1 = T * T * a0, T * T * a1
    J0, J1 = T**3 * j0, T**3 * j1
    d = q1 - q0
    c = np.zeros(NCOEF)
    c[0] = q0
    c[1] = V0
    c[2] = A0 / 2
    c[3] = J0 / 6
    c[4] = 35 * d - 20 * V0 - 15 * V1 - 5 * A0 + 2.5 * A1 - (2 / 3) * J0 - J1 / 6
    c[5] = -84 * d + 45 * V0 + 39 * V1 + 10 * A0 - 7 * A1 + J0 + J1 / 2
    c[6] = 70 * d - 36 * V0 - 34 * V1 - 7.5 * A0 + 6.5 * A1 - (2 / 3) * J0 - J1 / 2
    c[7] = -20 * d + 10 * V0 + 10 * V1 + 2 * A0 - 2 * A1 + J0 / 6 + J1 / 6
    return c


@cache
def _hermite_inverse(m: int) -> np.ndarray:
    """Inverse of the (2m x 2m) matrix mapping coefficients to scaled end derivatives."""
    n = 2 * m
    M = np.zeros((n, n))
    for d in range(m):
        M[d, d] = factorial(d)  # x = 0
        for k in range(d, n):  # x = 1
            M[m + d, k] = factorial(k) / factorial(k - d)
    inv = np.linalg.inv(M)
    inv.setflags(write=False)
    return inv


def hermite(T: float, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Coefficients in x of the degree 2m-1 polynomial matching m derivatives at both ends.

    ``start`` and ``end`` are (q, v, a, ...) of equal length m (1 <= m <= 5).
    """
    start = np.asarray(start, dtype=float)
    end = np.asarray(end, dtype=float)
    m = start.size
    if end.size != m or not 1 <= m <= NCOEF // 2:
        raise ValueError("start and end need the same number (1..5) of derivatives")
    scale = T ** np.arange(m)
    rhs = np.concatenate([start * scale, end * scale])
    rhs[m] -= start[0]  # solve for q - q0 to keep precision far from the origin
    rhs[0] = 0.0
    c = np.zeros(NCOEF)
    c[: 2 * m] = _hermite_inverse(m) @ rhs
    c[0] = start[0]
    return c
