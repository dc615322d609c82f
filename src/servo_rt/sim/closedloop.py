"""Closed-loop simulation: the C axis tick against a C plant, many periods per C call."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from servo_rt.core import Axis
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.errors import InputError
from servo_rt.planner.segments import SegmentTable
from servo_rt.plant.model import Plant
from servo_rt.plant.params import HdArmParams, SpongParams

#: output arrays of srt_sim_out, in order (float64 unless noted)
FIELDS = ("t", "ref_q", "ref_v", "ref_a", "ref_j", "ref_s", "q_cmp", "meas", "tau",
          "tau_applied", "tau_ff", "motor_q", "motor_v", "link_q", "link_v", "link_acc",
          "tip_acc", "shaft_torque")


@dataclass(frozen=True)
class GravityFF:
    """Gravity feed-forward in reference units (added to the tick when enabled):
    tau_ff += tau * sin(scale * q_ref); with ref_mode="motor" also
    q_cmp += shift * sin(scale * q_ref)."""

    tau: float      # N*m
    scale: float    # rad of link angle per reference unit
    shift: float    # reference units

    @staticmethod
    def for_plant(plant: Plant) -> GravityFF:
        """Exact static gravity terms of the plant (Spong: mgl, 1, mgl/k; HD arm at K1:
        mgl/N, 1/N, N*mgl/K1).  Zero for the two-mass model."""
        p = plant.params
        if isinstance(p, SpongParams):
            return GravityFF(p.mgl, 1.0, p.mgl / p.k)
        if isinstance(p, HdArmParams):
            return GravityFF(p.mgl / p.N, 1.0 / p.N, p.N * p.mgl / p.K1)
        return GravityFF(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SimResult:
    """Per-period samples at t_i = t0 + i*dt (numpy arrays of length n).

    ref (n, 5): reference q, v, a, j, s (reference units: motor-side rad for the HD
    arm); q_cmp: what the PID compared with; meas: the measurement fed back; tau:
    command N*m; tau_applied: torque over [t_i, t_i + dt) after delay and limit;
    motor_q/motor_v: motor side rad, rad/s; link_q/link_v/link_acc: link side;
    tip_acc: m/s^2 at the accelerometer; status: tick status codes.
    """

    t: np.ndarray
    ref: np.ndarray
    q_cmp: np.ndarray
    meas: np.ndarray
    tau: np.ndarray
    tau_applied: np.ndarray
    tau_ff: np.ndarray
    motor_q: np.ndarray
    motor_v: np.ndarray
    link_q: np.ndarray
    link_v: np.ndarray
    link_acc: np.ndarray
    tip_acc: np.ndarray
    shaft_torque: np.ndarray
    status: np.ndarray
    link_scale: float

    @property
    def load_q(self) -> np.ndarray:
        """Link angle in reference units (N * link angle for the HD arm)."""
        return self.link_q * self.link_scale

    @property
    def tracking_error(self) -> np.ndarray:
        """Reference minus the load (reference units)."""
        return self.ref[:, 0] - self.load_q


def _ptr(arr: np.ndarray, ctype: str = "double *"):
    return ffi.cast(ctype, ffi.from_buffer(arr))


def simulate(plant: Plant, axis: Axis, table: SegmentTable | None, duration: float, *,
             dt: float = 0.0005, delay: int = 0, feedback: str = "motor",
             gravity: GravityFF | None = None, t0: float = 0.0,
             tau_quantum: float = 0.0) -> SimResult:
    """Run ``round(duration/dt)`` control periods from t0 with the segments of ``table``
    queued on ``axis`` (fed in chunks if the table exceeds the queue).  The plant keeps
    its state (set it beforehand) and its time is set to t0.

    ``tau_quantum`` (N*m, 0 = off): the applied torque is rounded to the nearest multiple
    (ties to even) as a CiA 402 drive in CST does with its target torque 0x6071, given in
    per mille of the rated torque: pass ``rated_torque_nm / 1000`` to reproduce it."""
    if not (math.isfinite(duration) and duration > 0):
        raise InputError(f"simulation duration: must be > 0 s, got {duration!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"simulation dt: must be > 0 s, got {dt!r}")
    if delay not in (0, 1):
        raise InputError(f"simulation delay: 0 or 1 control period, got {delay!r}")
    if feedback not in ("motor", "link"):
        raise InputError(f"simulation feedback: 'motor' or 'link', got {feedback!r}")
    if not (math.isfinite(tau_quantum) and tau_quantum >= 0):
        raise InputError(f"simulation tau_quantum: must be >= 0 N*m (0: off), got "
                         f"{tau_quantum!r}")
    n = round(duration / dt)
    cfg = ffi.new("srt_sim_cfg *")
    cfg.dt = dt
    cfg.delay = delay
    cfg.feedback = lib.SRT_FB_MOTOR if feedback == "motor" else lib.SRT_FB_LINK
    cfg.link_scale = plant.link_scale
    cfg.tau_quantum = tau_quantum
    g = gravity or GravityFF(0.0, 0.0, 0.0)
    cfg.grav_tau, cfg.grav_scale, cfg.grav_shift = g.tau, g.scale, g.shift

    arrays = {name: np.zeros(n) for name in FIELDS}
    status = np.zeros(n, dtype=np.int32)
    out = ffi.new("srt_sim_out *")
    keep: list[Any] = []  # buffers must outlive the call
    done = ffi.new("uint64_t *")

    rows = table.data if table is not None else None
    next_row = 0
    i = 0
    while i < n:
        # push what fits; if rows remain, run only until shortly before the queued end
        if rows is not None and next_row < len(rows):
            room = axis.free
            take = min(room, len(rows) - next_row)
            if take:
                axis.push(SegmentTable(rows[next_row:next_row + take]))
                next_row += take
        if rows is not None and next_row < len(rows):
            t_queued_end = axis.queue_end[0]
            stop = math.floor((t_queued_end - t0) / dt) - 1
            stop = max(min(stop, n), i + 1)
        else:
            stop = n
        m = stop - i
        for name in FIELDS:
            view = arrays[name][i:stop]
            keep.append(view)
            setattr(out, name, _ptr(view))
        sview = status[i:stop]
        keep.append(sview)
        out.status = _ptr(sview, "int32_t *")
        rc = lib.srt_sim_run(axis.cdata, plant.cdata, cfg, t0 + i * dt, m, out, done)
        check("srt_sim_run", rc)
        i = stop
    ref = np.column_stack([arrays[k] for k in ("ref_q", "ref_v", "ref_a", "ref_j", "ref_s")])
    return SimResult(
        t=arrays["t"], ref=ref, q_cmp=arrays["q_cmp"], meas=arrays["meas"], tau=arrays["tau"],
        tau_applied=arrays["tau_applied"], tau_ff=arrays["tau_ff"], motor_q=arrays["motor_q"],
        motor_v=arrays["motor_v"], link_q=arrays["link_q"], link_v=arrays["link_v"],
        link_acc=arrays["link_acc"], tip_acc=arrays["tip_acc"],
        shaft_torque=arrays["shaft_torque"], status=status, link_scale=plant.link_scale,
    )
