"""Residual vibration and tracking of one move, from the drive's true state.

The two logs of a session are both one row per SYNC:

* the daemon's recording (``servo-rt run --record run.npz``, :mod:`servo_rt.daemon.recorder`):
  row ``i`` is the ``i``-th tick the loop ran; that tick sent the ``i``-th SYNC, and the
  torque it computed (``tau``) is applied by the drive from that SYNC on;
* the drive's step log (``servo-rt plant --log drive.csv``,
  :func:`servo_rt.drive.process.read_step_log`): row ``k`` is the true state at the ``k``-th
  SYNC (time ``k * dt`` of the plant) and the torque applied from then on.

So recording row ``i`` belongs to drive row ``k = i + offset`` with ``offset = 0``;
:func:`sync_offset` finds the offset from the torque both logs carry (recording ``tau``
rounded to per mille of the rated torque equals the drive's ``torque_cmd``), which also checks
that no SYNC went missing on the way.

The reference's time (``t`` in the recording, control time ``k * period`` of the loop's
deadline index) runs ahead of the plant's when the loop skips a deadline (overrun policy
"skip"): the metrics are on the plant's time, counted in SYNCs from the move start.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.demo.moves import MOVE_TIME, WINDOW_END

LOG_ARRAYS = ("k", "t", "torque_cmd", "motor_q", "motor_v", "link_q", "link_tip_acc",
              "position_counts")


@dataclass(frozen=True)
class DriveLog:
    """The drive's step log as arrays (s, rad motor side / link side, N*m, m/s^2, counts)."""

    k: np.ndarray
    t: np.ndarray
    torque_cmd: np.ndarray
    motor_q: np.ndarray
    motor_v: np.ndarray
    link_q: np.ndarray
    link_tip_acc: np.ndarray
    position_counts: np.ndarray
    state: np.ndarray

    @classmethod
    def from_rows(cls, rows: Sequence[Mapping[str, Any]]) -> DriveLog:
        cols: dict[str, Any] = {name: np.array([r[name] for r in rows], dtype=float)
                                for name in LOG_ARRAYS}
        cols["k"] = cols["k"].astype(np.int64)
        cols["position_counts"] = cols["position_counts"].astype(np.int64)
        cols["state"] = np.array([str(r["state"]) for r in rows])
        return cls(**cols)

    @classmethod
    def read(cls, path: str | Path) -> DriveLog:
        from servo_rt.drive.process import read_step_log

        return cls.from_rows(read_step_log(path))

    def __len__(self) -> int:
        return len(self.k)


@dataclass(frozen=True)
class Trace:
    """One move sampled every period of plant time from its start (sample j at j * dt).

    ref: reference position (rad, motor side) at that instant; load: N * link angle (rad,
    motor side); motor_q: motor angle from the encoder (rad, quantised); tip_acc: link-tip tangential acceleration
    (m/s^2); torque: motor torque applied over the next period (N*m); target: the move's end
    position (rad, motor side); skipped: loop deadlines skipped during the trace; following:
    the daemon's following error q_cmp - measured (rad, motor side) of the tick that computed
    that torque; stale: ticks whose TPDO had not arrived (the last position used again)."""

    dt: float
    t: np.ndarray
    ref: np.ndarray
    load: np.ndarray
    motor_q: np.ndarray
    tip_acc: np.ndarray
    torque: np.ndarray
    target: float
    skipped: int = 0
    following: np.ndarray | None = None
    stale_at: np.ndarray | None = None     # sample indices of the stale ticks
    skipped_at: np.ndarray | None = None   # sample indices after which deadlines were skipped

    @property
    def stale(self) -> int:
        return 0 if self.stale_at is None else int(self.stale_at.size)

    @property
    def tracking_error(self) -> np.ndarray:
        """Reference minus N * link angle (rad, motor side)."""
        return self.ref - self.load


class AlignmentError(RuntimeError):
    """The recording and the drive log do not line up SYNC by SYNC."""


def sync_offset(rec_tau: np.ndarray, drive_k: np.ndarray, drive_tau: np.ndarray,
                quantum: float, search: int = 40) -> tuple[int, float]:
    """(offset, worst mismatch in N*m): recording row i is the drive's SYNC k = i + offset.

    The offset with the most rows whose torque agrees to within half a quantum (N*m) wins;
    the worst mismatch is over the whole overlap at that offset."""
    if len(drive_k) == 0 or len(rec_tau) == 0:
        raise AlignmentError("empty log: the drive log or the recording has no rows")
    by_k = np.full(int(drive_k.max()) + 1, np.nan)
    by_k[drive_k[drive_k >= 0]] = drive_tau[drive_k >= 0]
    tol = 0.5 * quantum + 1e-12
    best: tuple[int, float, float] | None = None
    for off in sorted(range(-search, search + 1), key=abs):   # ties: the smaller shift
        i = np.arange(len(rec_tau))
        k = i + off
        ok = (k >= 0) & (k < len(by_k))
        if ok.sum() < min(10, len(rec_tau)):
            continue
        diff = np.abs(rec_tau[ok] - by_k[k[ok]])
        diff = diff[np.isfinite(diff)]
        if diff.size == 0:
            continue
        score = float(np.mean(diff <= tol))
        worst = float(diff.max())
        if best is None or score > best[1]:
            best = (off, score, worst)
    if best is None:
        raise AlignmentError("the recording and the drive log do not overlap")
    return best[0], best[2]


def move_start_row(rec_t: np.ndarray, t_start: float) -> int:
    """First recording row at or after the move's start (control time, s)."""
    i = int(np.searchsorted(rec_t, t_start - 1e-9, side="left"))
    if i >= len(rec_t):
        raise AlignmentError(f"the recording ends at {rec_t[-1]:.4f} s, before the move "
                             f"start {t_start:.4f} s")
    return i


def can_trace(rec: Mapping[str, np.ndarray], drive: DriveLog, offset: int, row: int,
              gear: float, dt: float, target: float, span: float = WINDOW_END) -> Trace:
    """The move starting at recording row ``row``: reference from the recording, everything
    else from the drive's true state, on the plant's time (SYNC count) from there."""
    n = round(span / dt)
    idx = np.searchsorted(drive.k, np.arange(row, row + n) + offset)
    if idx.size == 0 or idx[-1] >= len(drive) or not np.array_equal(
            drive.k[idx], np.arange(row, row + n) + offset):
        have = (int(drive.k[-1]) - (row + offset)) * dt if len(drive) else 0.0
        raise AlignmentError(f"the drive log covers only {max(have, 0.0):.3f} s of the "
                             f"{span:g} s after the move start")
    rows = np.arange(row, row + n)
    if rows[-1] >= len(rec["t"]):
        raise AlignmentError(f"the recording covers only {(len(rec['t']) - row) * dt:.3f} s "
                             f"of the {span:g} s after the move start")
    k = np.asarray(rec["k"])[rows]
    gaps = np.diff(k) - 1
    skipped = int(np.sum(gaps))
    skipped_at = np.repeat(np.arange(1, n), gaps.astype(np.int64))
    stale_at = np.flatnonzero(np.asarray(rec["fresh"])[rows] == 0) if "fresh" in rec else None
    return Trace(dt=dt, t=(drive.k[idx] - drive.k[idx[0]]) * dt,
                 ref=np.asarray(rec["q_ref"], dtype=float)[rows],
                 load=gear * drive.link_q[idx], motor_q=drive.motor_q[idx],
                 tip_acc=drive.link_tip_acc[idx], torque=drive.torque_cmd[idx],
                 target=target, skipped=skipped,
                 following=np.asarray(rec["error"], dtype=float)[rows], stale_at=stale_at,
                 skipped_at=skipped_at)


def state_during(rec: Mapping[str, np.ndarray], row: int, t_end: float) -> dict[str, int]:
    """Recording rows from the move start to its end per daemon state (names of
    servo_rt.daemon.state.State): a move should be MOVING throughout."""
    from servo_rt.daemon.state import State

    names = [s.value for s in State]
    t = np.asarray(rec["t"])
    end = int(np.searchsorted(t, t_end - 1e-9, side="left"))
    codes, counts = np.unique(np.asarray(rec["state"])[row:end], return_counts=True)
    return {names[int(c)] if 0 <= int(c) < len(names) else str(int(c)): int(n)
            for c, n in zip(codes, counts, strict=True)}


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def peak(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else float("nan")


def move_metrics(tr: Trace, move_time: float = MOVE_TIME,
                 window_end: float = WINDOW_END) -> dict[str, float]:
    """The residual-vibration row of one move (units in :data:`METRIC_UNITS`).

    Window: samples with move_time <= t < window_end (t from the move start, plant time)."""
    i0 = round(move_time / tr.dt)
    i1 = min(round(window_end / tr.dt), len(tr.t))
    win = slice(i0, i1)
    whole = slice(0, i1)
    err = tr.tracking_error[whole]
    return {
        "residual_accel_rms": rms(tr.tip_acc[win]),
        "residual_accel_peak": peak(tr.tip_acc[win]),
        "tracking_rms": rms(err),
        "tracking_max": peak(err),
        "max_abs_torque": peak(tr.torque[whole]),
        "final_error": float(tr.target - tr.motor_q[i1 - 1]),
        "final_link_error": float(tr.target - tr.load[i1 - 1]),
        "skipped_deadlines": float(tr.skipped),
        "stale_feedback": float(tr.stale),
        "glitches_in_window": float(_count_in(tr.stale_at, i0, i1) + _count_in(tr.skipped_at, i0, i1)),
    }


def _count_in(idx: np.ndarray | None, i0: int, i1: int) -> int:
    return 0 if idx is None else int(np.sum((idx >= i0) & (idx < i1)))


METRIC_UNITS = {
    "residual_accel_rms": "m/s^2, link-tip tangential acceleration, 0.82 s .. 2 s after the "
                          "move start (plant time)",
    "residual_accel_peak": "m/s^2 (as residual_accel_rms)",
    "tracking_rms": "rad, motor side: reference - 80 * link angle, 0 .. 2 s after the start",
    "tracking_max": "rad, motor side (as tracking_rms)",
    "max_abs_torque": "N*m, motor torque applied, 0 .. 2 s",
    "final_error": "rad, motor side: target - motor angle at 2 s",
    "final_link_error": "rad, motor side: target - 80 * link angle at 2 s",
    "skipped_deadlines": "loop deadlines skipped (overrun policy skip) during the 2 s",
    "stale_feedback": "ticks during the 2 s whose position TPDO had not arrived (the last "
                      "position used again)",
    "glitches_in_window": "stale ticks + skipped deadlines inside the residual window",
    "residual_ratio": "trapezoid residual_accel_rms / septic residual_accel_rms",
}


def residual_ratio(trapezoid: Mapping[str, float], septic: Mapping[str, float]) -> float:
    s = septic["residual_accel_rms"]
    return trapezoid["residual_accel_rms"] / s if s > 0 else float("inf")
