"""Fig. 5: PVT vs the jerk-continuous septic on the nine points, q to jerk plus snap."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.paper.common import knot_states, pyplot, write_json
from servo_rt.paper.ninepoints import waypoints
from servo_rt.planner import plan_pvt, plan_septic
from servo_rt.planner.segments import SegmentTable

NAMES = ("q", "v", "a", "j", "s")
UNITS = {
    "max_abs_q": "rad", "max_abs_v": "rad/s", "max_abs_a": "rad/s^2", "max_abs_j": "rad/s^3",
    "max_abs_s": "rad/s^4 (inside segments; PVT's snap is impulsive at knots)",
    "max_jump_q": "rad, largest jump at a knot (start/end against rest)",
    "max_jump_v": "rad/s", "max_jump_a": "rad/s^2", "max_jump_j": "rad/s^3",
    "max_jump_s": "rad/s^4",
    "max_diff_q_vs_septic": "rad, largest |q_method - q_septic| over the trajectory",
    "max_diff_v_vs_septic": "rad/s",
}


def metrics(table: SegmentTable, t: np.ndarray, ref: np.ndarray) -> dict[str, Any]:
    st = table.evaluate(t)
    left, right = knot_states(table)
    out: dict[str, Any] = {}
    for i, n in enumerate(NAMES):
        out[f"max_abs_{n}"] = float(np.max(np.abs(st[:, i])))
    for i, n in enumerate(NAMES):
        out[f"max_jump_{n}"] = float(np.max(np.abs(right[:, i] - left[:, i])))
    out["max_diff_q_vs_septic"] = float(np.max(np.abs(st[:, 0] - ref[:, 0])))
    out["max_diff_v_vs_septic"] = float(np.max(np.abs(st[:, 1] - ref[:, 1])))
    return out


def run(out: Path | None = None, plots: bool = True) -> dict[str, Any]:
    wps = waypoints()
    tables = {"pvt": plan_pvt(wps), "septic": plan_septic(wps)}
    t = np.linspace(0.0, tables["septic"].t_end, 4001)
    ref = tables["septic"].evaluate(t)
    data: dict[str, Any] = {name: metrics(tab, t, ref) for name, tab in tables.items()}
    data["units"] = UNITS
    if out is not None:
        write_json(Path(out) / "fig5.json", data)
        if plots:
            plt = pyplot()
            fig, axs = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
            labels = ("q, rad", "v, rad/s", "a, rad/s^2", "j, rad/s^3", "snap, rad/s^4")
            for name, tab in tables.items():
                st = tab.evaluate(t)
                for i in range(5):
                    axs[i].plot(t, st[:, i], label=name, lw=0.9)
            for i in range(5):
                axs[i].set_ylabel(labels[i])
                axs[i].grid(alpha=0.3)
            axs[0].legend()
            axs[-1].set_xlabel("t, s")
            axs[0].set_title("Fig. 5: PVT vs jerk-continuous septic, nine points")
            fig.tight_layout()
            fig.savefig(Path(out) / "fig5.png", dpi=110)
            plt.close(fig)
    return data
