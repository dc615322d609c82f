"""Plots (matplotlib is an optional extra: pip install 'servo-rt[plot]')."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.errors import InputError

LABELS = {
    "q": "q (rad)", "v": "v (rad/s)", "a": "a (rad/s²)", "j": "jerk (rad/s³)",
    "s": "snap (rad/s⁴)", "tau_ff": "τ_ff (N·m)",
}


def pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("plotting needs matplotlib: pip install 'servo-rt[plot]'") from None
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
