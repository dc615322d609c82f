"""Plots (matplotlib is an optional extra: pip install 'servo-rt[plot]')."""
from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.errors import InputError
from servo_rt.inputs import PLOT_HINT

LABELS = {
    "q": "q (rad)", "v": "v (rad/s)", "a": "a (rad/s²)", "j": "jerk (rad/s³)",
    "s": "snap (rad/s⁴)", "tau_ff": "τ_ff (N·m)",
}


def pyplot_or_none() -> Any | None:
    """matplotlib.pyplot on the Agg backend, or None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def pyplot() -> Any:
    plt = pyplot_or_none()
    if plt is None:
        raise InputError(f"drawing needs matplotlib, which is not installed: {PLOT_HINT}")
    return plt


def plot_trajectories(curves: Sequence[tuple[str, list[str], np.ndarray]], out: Path,
                      title: str = "") -> Path:
    """One subplot per quantity (q, v, a, j, s[, tau_ff]); each curve a (label, header, rows)."""
    plt = pyplot()
    keys: list[str] = []
    for _, header, _ in curves:
        for h in header:
            base = h.rsplit(".", 1)[-1]
            if base in LABELS and base not in keys:
                keys.append(base)
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 1.9 * len(keys) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for label, header, rows in curves:
        t = rows[:, header.index("t")]
        for ax, key in zip(axes, keys, strict=True):
            for col, h in enumerate(header):
                if h.rsplit(".", 1)[-1] == key:
                    joint = h.rsplit(".", 1)[0] if "." in h else ""
                    name = f"{label} {joint}".strip()
                    ax.plot(t, rows[:, col], label=name, lw=1.2)
    for ax, key in zip(axes, keys, strict=True):
        ax.set_ylabel(LABELS[key])
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ---- daemon recordings (servo-rt run --record RUN.npz|RUN.csv) ------------------------------

RECORDING_PANELS = (
    ("position", "position (rad)"),
    ("torque", "torque (N·m)"),
    ("error", "following error (rad)"),
    ("link_acc", "link-tip acc. (m/s²)"),
)
#: the fields a daemon recording must have (servo_rt.daemon.recorder.DTYPE)
RECORDING_FIELDS = ("t", "q_ref", "q", "error", "tau", "tau_ff", "link_acc")

#: `status` loop statistics (servo_rt.daemon.rt.RtLoop.snapshot) drawn by plot_loop_latency
LATENCY_KEYS = (("wake_latency_us", "wake latency"), ("start_latency_us", "start latency"),
                ("work_us", "work"), ("cycle_us", "cycle time"))


def is_recording(path: str | Path) -> bool:
    """A daemon recording (.npz, the journal of one, ``.part``, or a .csv whose header has the
    recorder's fields)."""
    path = Path(path)
    if path.suffix in (".npz", ".part"):
        return True
    from servo_rt.daemon.recorder import CSV_JOINTS

    try:
        with open(path, encoding="utf-8") as fh:
            line = fh.readline()
            if line.startswith(CSV_JOINTS):
                line = fh.readline()
    except (OSError, UnicodeDecodeError):
        return False
    header = [h.strip() for h in line.split(",")]
    return all(f in header for f in RECORDING_FIELDS)


def load_recording(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """A daemon recording as arrays per joint (name -> field -> array); InputError names the
    file and what is wrong."""
    from servo_rt.daemon.recorder import load_joints

    path = Path(path)
    try:
        joints = load_joints(path)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: cannot read a daemon recording: {exc}") from None
    for data in joints.values():
        missing = [f for f in RECORDING_FIELDS if f not in data]
        if missing:
            raise InputError(f"{path}: not a daemon recording (missing field {missing[0]!r}; "
                             f"expected {', '.join(RECORDING_FIELDS)})")
    if not any(len(d["t"]) for d in joints.values()):
        raise InputError(f"{path}: the recording has no rows")
    return joints


def _draw_recording(axes: Any, i: int, label: str, d: dict[str, np.ndarray],
                    several: bool) -> None:
    """One recording's curves into the panels ``axes`` (RECORDING_PANELS order)."""
    t = d["t"]
    pre = f"{label} " if several else ""
    c, c2 = f"C{2 * i}", f"C{2 * i + 1}"
    axes[0].plot(t, d["q_ref"], color=c, lw=1.2, label=f"{pre}reference")
    axes[0].plot(t, d["q"], color=c2, lw=0.8, ls="--", label=f"{pre}measured")
    axes[1].plot(t, d["tau"], color=c, lw=0.8, label=f"{pre}τ command")
    axes[1].plot(t, d["tau_ff"], color=c2, lw=0.8, label=f"{pre}τ_ff")
    axes[2].plot(t, d["error"], color=c, lw=0.8, label=f"{pre}q_cmp − q")
    acc = d["link_acc"]
    if np.isfinite(acc).any():
        axes[3].plot(t, acc, color=c, lw=0.6, label=f"{pre}tip acc.")
    else:
        axes[3].text(0.5, 0.5, "no link-acceleration TPDO in this recording",
                     transform=axes[3].transAxes, ha="center", va="center")


def plot_recording_joints(runs: Sequence[tuple[str, dict[str, dict[str, np.ndarray]]]],
                          joints: Sequence[str], out: Path, title: str = "") -> Path:
    """A column of panels per joint (reference vs measured, torque, following error, link-tip
    acceleration over the control time), one curve set per recording."""
    plt = pyplot()
    rows, cols = len(RECORDING_PANELS), len(joints)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols + 1.0, 2.0 * rows + 0.8),
                             sharex="col", squeeze=False)
    for col, name in enumerate(joints):
        for i, (label, by_joint) in enumerate(runs):
            if name in by_joint:
                _draw_recording(axes[:, col], i, label, by_joint[name], len(runs) > 1)
        axes[0, col].set_title(name)
        axes[-1, col].set_xlabel("control time t (s)")
        for r in range(rows):
            axes[r, col].grid(True, alpha=0.3)
    for r, (_, ylabel) in enumerate(RECORDING_PANELS):
        axes[r, 0].set_ylabel(ylabel)
        axes[r, 0].legend(loc="best", fontsize=6)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_recordings(runs: Sequence[tuple[str, dict[str, np.ndarray]]], out: Path,
                    title: str = "", loop: dict[str, Any] | None = None) -> Path:
    """Reference vs measured, torque (command and feed-forward), following error and link-tip
    acceleration over the loop's control time, one curve set per recording; with ``loop``
    (the ``loop`` part of ``status``) a fifth panel with the tick timing percentiles."""
    plt = pyplot()
    hist = any("latency_us" in d and np.any(d["latency_us"] > 0) for _, d in runs)
    n = len(RECORDING_PANELS) + (1 if loop else 0) + (1 if hist else 0)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.0 * n + 0.6))
    axes = np.atleast_1d(axes)
    for i, (label, d) in enumerate(runs):
        _draw_recording(axes, i, label, d, len(runs) > 1)
    for ax, (_, ylabel) in zip(axes, RECORDING_PANELS, strict=False):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes[len(RECORDING_PANELS) - 1].set_xlabel("control time t (s)")
    if hist:
        plot_latency_histogram(axes[len(RECORDING_PANELS)], runs)
    if loop:
        plot_loop_latency(axes[-1], loop)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_latency_histogram(ax: Any, runs: Sequence[tuple[str, dict[str, np.ndarray]]]) -> None:
    """Histogram (log counts) of the ticks' wake-up latency, with p50 and p99 marked."""
    for i, (label, d) in enumerate(runs):
        lat = d.get("latency_us")
        if lat is None or not np.any(lat > 0):
            continue
        lat = lat[lat > 0]
        bins = np.logspace(0, np.log10(max(lat.max(), 10.0)) + 0.05, 60)
        ax.hist(lat, bins=bins, histtype="step", color=f"C{2 * i}",
                label=f"{label} ({lat.size} ticks)" if len(runs) > 1 else f"{lat.size} ticks")
        for q, ls in ((50, "--"), (99, ":")):
            v = float(np.percentile(lat, q))
            ax.axvline(v, color=f"C{2 * i}", ls=ls, lw=0.8, label=f"p{q} {v:.0f} µs")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tick wake-up latency (µs)")
    ax.set_ylabel("ticks")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)


def plot_loop_latency(ax: Any, loop: dict[str, Any]) -> None:
    """Grouped bars: p50, p99, p99.9 and max (us) of the loop's timing quantities (log y)."""
    stats = ("p50", "p99", "p999", "max")
    names = [(k, lab) for k, lab in LATENCY_KEYS if isinstance(loop.get(k), dict)]
    width = 0.8 / max(1, len(stats))
    x = np.arange(len(names))
    for j, s in enumerate(stats):
        vals = [float(loop[k].get(s, np.nan)) for k, _ in names]
        bars = ax.bar(x + (j - 1.5) * width, vals, width, label=s.replace("p999", "p99.9"))
        for b, v in zip(bars, vals, strict=True):
            if np.isfinite(v):
                ax.annotate(f"{v:.0f}", (b.get_x() + b.get_width() / 2, v), ha="center",
                            va="bottom", fontsize=6)
    period = loop.get("period_s")
    if period:
        ax.axhline(period * 1e6, color="k", lw=0.6, ls="--", label=f"period {period * 1e6:g} us")
    ax.set_xticks(x, [lab for _, lab in names])
    ax.set_yscale("log")
    ax.set_ylabel("µs")
    ax.set_title(f"loop timing ({loop.get('ticks', '?')} ticks, {loop.get('overruns', '?')} "
                 f"overruns, {loop.get('missed', '?')} deadlines skipped)", fontsize=9)
    ax.legend(fontsize=7, ncol=5)
    ax.grid(True, axis="y", alpha=0.3)
