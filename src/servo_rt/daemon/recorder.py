"""Telemetry recording: every tick (or every n-th) into preallocated blocks, saved on exit.

The daemon's mainline thread copies the servo thread's telemetry samples (one per axis and
cycle, servo_rt.daemon.servo) into numpy blocks; a new block (``np.empty``, no zeroing) is
taken every ``BLOCK`` rows. ``save()`` writes ``.npz`` (numpy arrays, one per field) or
``.csv`` (header = field names). Units: s, rad (axis side), N*m, m/s^2.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.core.ffi import lib
from servo_rt.daemon.state import State

BLOCK = 20_000
STATE_CODES = {s: i for i, s in enumerate(State)}
FAULT_MODE = lib.SRT_AX_FAULT     # srt_servo_sample.mode of a latched fault

DTYPE = np.dtype([
    ("k", "<i8"), ("t", "<f8"),                       # tick index, control time (s)
    ("q_ref", "<f8"), ("v_ref", "<f8"), ("a_ref", "<f8"), ("j_ref", "<f8"), ("s_ref", "<f8"),
    ("q_cmp", "<f8"),                                 # position the PID compares with (rad)
    ("q", "<f8"), ("error", "<f8"),                   # measured (rad), q_cmp - q (rad)
    ("tau", "<f8"), ("tau_ff", "<f8"), ("tau_p", "<f8"), ("tau_i", "<f8"), ("tau_d", "<f8"),
    ("link_acc", "<f8"), ("link_q", "<f8"),           # tip acceleration (m/s^2), link (rad)
    ("status", "<i4"), ("state", "<i4"), ("fresh", "<i1"),
    ("latency_us", "<f4"),                            # wake-up latency of the tick (us)
])

NAMES: tuple[str, ...] = DTYPE.names or ()
UNITS = {"t": "s", "q_ref": "rad", "v_ref": "rad/s", "a_ref": "rad/s^2", "j_ref": "rad/s^3",
         "s_ref": "rad/s^4", "q_cmp": "rad", "q": "rad", "error": "rad", "tau": "N*m",
         "tau_ff": "N*m", "tau_p": "N*m", "tau_i": "N*m", "tau_d": "N*m", "link_acc": "m/s^2",
         "link_q": "rad", "latency_us": "us"}


class Recorder:
    def __init__(self, path: Path, decimation: int = 1) -> None:
        if path.suffix not in (".npz", ".csv"):
            raise ValueError(f"telemetry file {path}: must end in .npz or .csv")
        self.path = path
        self.decimation = max(1, int(decimation))
        self.blocks: list[np.ndarray] = [np.empty(BLOCK, DTYPE)]
        self.n = 0  # rows in the last block

    def push_samples(self, s: np.ndarray, t: np.ndarray, state: State) -> None:
        """Rows from the servo thread's samples (``ServoThread.samples()``, one axis) with
        their control times ``t`` (s). ``state``: the daemon's state when they were read; a
        row whose cycle latched a fault in C is FAULT from that cycle on."""
        keep = s["index"] % self.decimation == 0
        s, t = s[keep], t[keep]
        code = STATE_CODES[state]
        while len(s):
            if self.n == BLOCK:
                self.blocks.append(np.empty(BLOCK, DTYPE))
                self.n = 0
            m = min(len(s), BLOCK - self.n)
            b = self.blocks[-1][self.n:self.n + m]
            part = s[:m]
            b["k"] = part["index"]
            b["t"] = t[:m]
            for dst, src in (("q_ref", "ref_q"), ("v_ref", "ref_v"), ("a_ref", "ref_a"),
                             ("j_ref", "ref_j"), ("s_ref", "ref_s"), ("q_cmp", "q_cmp"),
                             ("q", "meas"), ("error", "error"), ("tau", "tau"),
                             ("tau_ff", "tau_ff"), ("tau_p", "tau_p"), ("tau_i", "tau_i"),
                             ("tau_d", "tau_d"), ("link_acc", "link_acc"),
                             ("link_q", "link_q"), ("status", "tick_status"),
                             ("fresh", "fresh")):
                b[dst] = part[src]
            b["state"] = np.where(part["mode"] == FAULT_MODE, STATE_CODES[State.FAULT], code)
            b["latency_us"] = part["latency_ns"] * 1e-3
            self.n += m
            s, t = s[m:], t[m:]

    def data(self) -> np.ndarray:
        parts = self.blocks[:-1] + [self.blocks[-1][: self.n]]
        return np.concatenate(parts) if parts else np.empty(0, DTYPE)

    def save(self) -> Path:
        data = self.data()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix == ".npz":
            arrays: dict[str, Any] = {name: data[name] for name in NAMES}
            np.savez(self.path, **arrays, units=np.array([f"{k}={v}" for k, v in UNITS.items()]),
                     states=np.array([s.value for s in State]))
        else:
            header = ",".join(NAMES)
            cols = np.column_stack([data[n].astype(float) for n in NAMES])
            np.savetxt(self.path, cols, delimiter=",", header=header, comments="", fmt="%.10g")
        return self.path


def load(path: str | Path) -> dict[str, np.ndarray]:
    """A recording as a dict of arrays (either format)."""
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {k: z[k] for k in z.files if k not in ("units", "states")}
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {n: data[n] for n in data.dtype.names or ()}
