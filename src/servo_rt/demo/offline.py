"""The demo's session in the offline closed-loop simulator (C axis tick against the C plant).

Built from the same two files as the processes (the daemon's axis TOML for PID, feed-forward
and torque limit; the drive's plant TOML for the arm), with the loop timing of the CAN
exchange reproduced exactly:

* the daemon's tick ``i`` sees the TPDO that answered SYNC ``i - 1`` (the state one period
  old) and the reference at its own time, and the drive applies the torque from SYNC ``i``
  for one period. That is the simulator's ``delay = 1`` with the reference evaluated one
  period ahead, so the simulator runs on a clock one period ahead of the plant's time;
* the applied torque is rounded to per mille of the rated torque, as the drive rounds the
  target torque 0x6071 (``tau_quantum``);
* the latched torque (``tau_pending``) carries over from one move to the next: one plant,
  one axis, one session, the gap between the moves as long as it was on the bus.

What it does not reproduce: deadlines the daemon skipped (the reference then jumps ahead of
the plant's time on the bus) and frames lost on the bus.
"""
from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.core import Axis
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.daemon.config import AxisSection, load_config
from servo_rt.demo.analysis import Trace
from servo_rt.demo.moves import MoveSpec
from servo_rt.drive.config import DriveConfig
from servo_rt.drive.process import make_plant
from servo_rt.errors import InputError
from servo_rt.plant.model import Plant

_OUT = ("t", "ref_q", "q_cmp", "meas", "tau", "tau_applied", "tau_ff", "motor_q", "link_q",
        "tip_acc")


@dataclass(frozen=True)
class OfflineSetup:
    axis: AxisSection
    period: float           # s
    plant: Plant            # a fresh plant at rest
    tau_quantum: float      # N*m, per mille of the rated torque
    ff_configured: bool     # feed-forward on by default in the axis configuration


def setup_from_files(axis_toml: str | Path, plant_toml: str | Path) -> OfflineSetup:
    cfg = load_config(axis_toml)
    return setup_of(cfg.axes[0], cfg.loop.period_s, DriveConfig.load(plant_toml),
                    str(plant_toml))


def setup_of(ax: AxisSection, period: float, dcfg: DriveConfig, where: str,
             table: str = "plant") -> OfflineSetup:
    """One axis of a daemon configuration against the plant of one drive (``where``,
    ``table``: the plant file and the node's table, for the messages)."""
    port = make_plant(dcfg, where, table)
    plant = getattr(port, "plant", None)
    if not isinstance(plant, Plant):
        raise InputError(f"{where}: [{table}] model must be a C plant model (two_mass, "
                         f"spong, hd_arm) for the offline comparison")
    quantum = dcfg.rated_torque_mNm / 1e6   # 1 per mille of rated torque, N*m
    return OfflineSetup(ax, period, plant, quantum, bool(ax.feedforward.enabled))


def _feedforward(ax: AxisSection) -> Any:
    from servo_rt.daemon.runtime import feedforward_of

    return feedforward_of(ax)


class _Session:
    """One plant and one axis stepped in consecutive chunks, the latched torque kept."""

    def __init__(self, setup: OfflineSetup) -> None:
        self.setup = setup
        ax = setup.axis
        self.dt = setup.period
        ff = _feedforward(ax)
        self.axis = Axis(ax.pid_params(self.dt), ff, ff_enabled=False,
                         ref_mode="motor" if ax.feedforward.reference == "motor" else "load",
                         friction=ax.friction_ff())
        self.has_ff = ff is not None
        self.plant = setup.plant
        self.plant.set_state([0.0, 0.0, 0.0, 0.0], 0.0)
        self.cfg = ffi.new("srt_sim_cfg *")
        self.cfg.dt = self.dt
        self.cfg.delay = 1
        self.cfg.feedback = lib.SRT_FB_MOTOR
        self.cfg.link_scale = self.plant.link_scale
        self.cfg.tau_pending = 0.0
        try:
            self.cfg.tau_quantum = setup.tau_quantum
            self.quantised = setup.tau_quantum > 0
        except AttributeError:      # a C core built before srt_sim_cfg.tau_quantum
            self.quantised = False
        self.i = 0                       # periods run so far (plant time i * dt)
        self.chunks: list[dict[str, np.ndarray]] = []

    def run(self, n: int) -> None:
        arrays = {k: np.zeros(n) for k in _OUT}
        status = np.zeros(n, dtype=np.int32)
        out = ffi.new("srt_sim_out *")
        keep = []
        for k, arr in arrays.items():
            p = ffi.cast("double *", ffi.from_buffer(arr))
            keep.append(p)
            setattr(out, k, p)
        out.status = ffi.cast("int32_t *", ffi.from_buffer(status))
        done = ffi.new("uint64_t *")
        # the simulator's clock runs one period ahead of the plant's (see the module notes)
        t0 = (self.i + 1) * self.dt
        check("srt_sim_run", lib.srt_sim_run(self.axis.cdata, self.plant.cdata, self.cfg, t0,
                                             n, out, done))
        arrays["status"] = status.astype(float)
        self.chunks.append(arrays)
        self.i += n

    def data(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate([c[k] for c in self.chunks]) for k in self.chunks[0]}


def simulate_session(setup: OfflineSetup, moves: Sequence[MoveSpec], starts: Sequence[float],
                     span: float, q0: float = 0.0) -> list[Trace]:
    """Each move from its start time (s of plant time, increasing) for ``span`` s.

    Returns one :class:`Trace` per move on the same footing as the CAN traces: sample j at
    j * dt after the move start holds the reference at that instant, the true state then, the
    torque applied over the next period."""
    if len(moves) != len(starts):
        raise ValueError("one start time per move")
    if any(b <= a for a, b in itertools.pairwise(starts)) or starts[0] <= 0:
        raise ValueError("move starts must be > 0 and increasing")
    s = _Session(setup)
    dt = s.dt
    rows = [round(t / dt) for t in starts]
    n_span = round(span / dt)
    q = q0
    for mv, r in zip(moves, rows, strict=True):
        if r > s.i:
            s.run(r - s.i)                                    # hold until the move starts
        s.axis.cdata.ff_enabled = 1 if (mv.uses_ff(setup.ff_configured) and s.has_ff) else 0
        s.axis.push(mv.table(q, r * dt))
        q += mv.distance
    s.run(rows[-1] + n_span + 1 - s.i)
    d = s.data()
    traces = []
    q = q0
    for mv, r in zip(moves, rows, strict=True):
        j = np.arange(r, r + n_span)
        # ref[j - 1] is the reference at plant time j * dt (the clock runs one period ahead)
        traces.append(Trace(dt=dt, t=(j - r) * dt, ref=d["ref_q"][j - 1],
                            load=d["link_q"][j] * s.plant.link_scale, motor_q=d["meas"][j],
                            tip_acc=d["tip_acc"][j], torque=d["tau_applied"][j],
                            target=q + mv.distance, skipped=0,
                            following=d["q_cmp"][j - 1] - d["meas"][j - 1]))
        q += mv.distance
    return traces
