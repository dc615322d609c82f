"""The demo's output: the residual-vibration table (CAN beside offline), JSON, PNG plots."""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.demo.analysis import Trace
from servo_rt.demo.moves import MOVE_TIME, WINDOW_END

ROWS = (
    ("residual_accel_rms", "tip acc. RMS 0.82-2 s", "m/s^2"),
    ("residual_accel_peak", "tip acc. peak 0.82-2 s", "m/s^2"),
    ("tracking_rms", "tracking RMS 0-2 s", "rad"),
    ("tracking_max", "tracking max 0-2 s", "rad"),
    ("max_abs_torque", "max |torque|", "N*m"),
    ("final_error", "final error, encoder", "rad"),
    ("final_link_error", "final error, 80*link", "rad"),
    ("skipped_deadlines", "deadlines skipped", "-"),
    ("stale_feedback", "ticks without fresh TPDO", "-"),
)


def _num(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    if x == 0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.3e}"
    return f"{x:.4g}"


def table_lines(results: Mapping[str, Mapping[str, Mapping[str, float]]],
                labels: Mapping[str, str], columns: Sequence[str] = ("can", "offline"),
                headers: Mapping[str, str] | None = None) -> list[str]:
    """``results[move][column][metric]``; one column pair per move."""
    headers = headers or {"can": "CAN", "offline": "offline"}
    moves = list(results)
    w0, wu, wc = 24, 6, 11
    span = wc * len(columns)
    line1 = f"  {'':<{w0}} {'':<{wu}}" + "".join(f"{labels[m][:span - 2]:>{span}}" for m in moves)
    line2 = f"  {'':<{w0}} {'unit':<{wu}}" + "".join(
        "".join(f"{headers[c]:>{wc}}" for c in columns) for _ in moves)
    out = [line1, line2]
    for key, name, unit in ROWS:
        cells = ""
        for m in moves:
            for c in columns:
                v = results[m].get(c, {}).get(key)
                cells += f"{_num(v) if v is not None else '-':>{wc}}"
        out.append(f"  {name:<{w0}} {unit:<{wu}}{cells}")
    return out


# ---- plots ------------------------------------------------------------------------------------

def _shade(ax: Any) -> None:
    ax.axvspan(MOVE_TIME, WINDOW_END, color="0.9", zorder=0)
    ax.axvline(MOVE_TIME, color="k", lw=0.5, ls="--")
    ax.grid(alpha=0.3)


def plot_tip_acc(can: Mapping[str, Trace], offline: Mapping[str, Trace],
                 labels: Mapping[str, str], path: Path) -> Path:
    """Link-tip acceleration of both moves over the time since their start, CAN and offline;
    the bottom panel zooms on the residual window (0.82 s .. 2 s, shaded)."""
    from servo_rt.plotting import pyplot

    plt = pyplot()
    fig, axs = plt.subplots(3, 1, figsize=(10, 9))
    for i, key in enumerate(can):
        for ax in (axs[i], axs[2]):
            ax.plot(can[key].t, can[key].tip_acc, lw=0.8, color=f"C{2 * i}",
                    label=f"{labels[key]} (CAN)")
            if key in offline:
                ax.plot(offline[key].t, offline[key].tip_acc, lw=0.8, ls="--",
                        color=f"C{2 * i + 1}", label=f"{labels[key]} (offline)")
        axs[i].set_ylabel("tip acc. (m/s²)")
        axs[i].set_title(labels[key], fontsize=10)
        axs[i].legend(fontsize=8, loc="upper right")
    axs[2].set_xlim(MOVE_TIME, WINDOW_END)
    lo = [np.abs(tr.tip_acc[(tr.t >= MOVE_TIME)]).max() for tr in can.values()]
    lim = max(lo) * 1.1 if lo and max(lo) > 0 else 1.0
    axs[2].set_ylim(-lim, lim)
    axs[2].set_title("residual window 0.82 s .. 2 s after the move start", fontsize=10)
    axs[2].set_ylabel("tip acc. (m/s²)")
    axs[2].legend(fontsize=8, loc="upper right")
    axs[2].set_xlabel("time since the move start, plant time (s)")
    for ax in axs:
        _shade(ax)
    fig.suptitle("Fig. 9 over CAN: link-tip tangential acceleration")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_moves(can: Mapping[str, Trace], offline: Mapping[str, Trace],
               labels: Mapping[str, str], path: Path) -> Path:
    """Per move (columns): reference vs measured, torque, following error (the daemon's
    q_cmp - q) and tracking error (reference - 80 * link angle)."""
    from servo_rt.plotting import pyplot

    plt = pyplot()
    keys = list(can)
    fig, axs = plt.subplots(4, len(keys), figsize=(6 * len(keys), 10), squeeze=False)
    for j, key in enumerate(keys):
        c, o = can[key], offline.get(key)
        a = axs[:, j]
        a[0].plot(c.t, c.ref, lw=1.2, label="reference")
        a[0].plot(c.t, c.motor_q, lw=0.8, ls="--", label="motor (CAN)")
        a[0].plot(c.t, c.load, lw=0.8, ls=":", label="80 × link (CAN)")
        a[1].plot(c.t, c.torque, lw=0.8, label="CAN")
        a[2].plot(c.t, c.following if c.following is not None else np.zeros_like(c.t),
                  lw=0.8, label="CAN")
        a[3].plot(c.t, c.tracking_error, lw=0.8, label="CAN")
        if o is not None:
            a[1].plot(o.t, o.torque, lw=0.8, ls="--", label="offline")
            if o.following is not None:
                a[2].plot(o.t, o.following, lw=0.8, ls="--", label="offline")
            a[3].plot(o.t, o.tracking_error, lw=0.8, ls="--", label="offline")
        a[0].set_title(labels[key], fontsize=10)
        a[0].set_ylabel("position (rad, motor)")
        a[1].set_ylabel("torque (N·m)")
        a[2].set_ylabel("following err. q_cmp−q (rad)")
        a[3].set_ylabel("ref − 80·link (rad)")
        a[3].set_xlabel("time since the move start, plant time (s)")
        for ax in a:
            _shade(ax)
            ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_latency(loop: Mapping[str, Any], path: Path) -> Path:
    from servo_rt.plotting import plot_loop_latency, pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 1, figsize=(8, 4))
    plot_loop_latency(ax, dict(loop))
    fig.suptitle("daemon loop timing from `status` (percentiles of the C histograms, 1 µs bins)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
