"""Shared helpers of the paper reproductions: metrics, FF torque steps, JSON output."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from servo_rt import jsonreport
from servo_rt.core import FeedForward
from servo_rt.planner.segments import SegmentTable


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def peak(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else 0.0


def knot_states(table: SegmentTable) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) limits of q..s at every knot, including start and end (rest outside)."""
    d = table.data
    n = len(d)
    left = np.zeros((n + 1, 5))
    right = np.zeros((n + 1, 5))
    for i in range(n):
        row = SegmentTable(d[i:i + 1])
        right[i] = row.evaluate(float(d[i]["t0"]))[0]
        left[i + 1] = row.end_state()
    left[0] = right[0]
    left[0, 1:] = 0.0  # at rest before the start
    right[n] = left[n]
    right[n, 1:] = 0.0  # at rest after the end
    return left, right


def max_ff_step(table: SegmentTable, ff: FeedForward) -> float:
    """Largest jump of the feed-forward torque (N*m) at a knot (start and end included)."""
    left, right = knot_states(table)
    return float(np.max(np.abs(ff.torque(right) - ff.torque(left))))


def write_json(path: Path, data: dict[str, Any]) -> None:
    """The figure's metrics as JSON (servo_rt.jsonreport)."""
    jsonreport.write_json(path, data)


def pyplot() -> Any:
    """matplotlib.pyplot on the non-interactive Agg backend (InputError with the pip command
    if matplotlib is not installed: servo_rt.plotting)."""
    from servo_rt.plotting import pyplot as plt

    return plt()
