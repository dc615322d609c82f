"""Telemetry recording that survives a crash: every tick (or every n-th), in chunks.

The daemon's mainline thread copies the servo thread's telemetry samples (one per axis and
cycle, servo_rt.daemon.servo) into a numpy block; about once a second (``CHUNK_S``) the rows
are appended to a **journal** beside the recording, ``<path>.part``: one JSON header line
(format, the record's dtype, units, state names), then fixed-size binary records, flushed
and fsync'ed per chunk. A SIGKILL or a power loss loses at most the last chunk, and a
partly written last record is ignored when the journal is read. ``save()`` (the clean
shutdown) writes the recording itself, ``.npz`` (numpy arrays, one per field) or ``.csv``
(header = field names, after a ``# joints=...`` line), from the journal, and removes the
journal. :func:`load` reads either, and the journal of a run that did not end cleanly. Every
joint of the robot is recorded: one row per joint and tick, ``axis`` = the joint's index in
``joints`` (the header's list of names); :func:`load` returns one joint's rows (the first by
default), :func:`load_joints` all of them. Memory stays bounded: only the rows of the current
chunk are held. Units: s, rad (axis side), N*m, m/s^2.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.core.ffi import lib
from servo_rt.daemon.state import State

BLOCK = 20_000
CHUNK_S = 1.0              # s between journal writes
JOURNAL = ".part"          # suffix of the journal beside the recording
MAGIC = "servo-rt-recording-journal/1"
CSV_JOINTS = "# joints="   # first line of a CSV recording: the joint names, comma-separated
STATE_CODES = {s: i for i, s in enumerate(State)}
FAULT_MODE = lib.SRT_AX_FAULT     # srt_servo_sample.mode of a latched fault

DTYPE = np.dtype([
    ("k", "<i8"), ("t", "<f8"),                       # tick index, control time (s)
    ("axis", "<i2"),                                  # the joint: index into ``joints``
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
    """``joints``: the names of the servo thread's axes in index order."""

    def __init__(self, path: Path, decimation: int = 1,
                 joints: Sequence[str] = ("joint1",)) -> None:
        if path.suffix not in (".npz", ".csv"):
            raise ValueError(f"telemetry file {path}: must end in .npz or .csv")
        self.path = path
        self.joints = tuple(joints)
        self.decimation = max(1, int(decimation))
        self.blocks: list[np.ndarray] = [np.empty(BLOCK, DTYPE)]
        self.n = 0  # rows in the last block
        self.rows = 0           # rows written to the journal
        self._last_state = STATE_CODES[State.IDLE]   # state code of the last row pushed
        self.journal = journal_path(path)
        self._fh = open(self.journal, "wb")  # noqa: SIM115 - closed by save()
        header = {"format": MAGIC, "dtype": DTYPE.descr, "units": UNITS,
                  "states": [st.value for st in State], "joints": list(self.joints)}
        self._fh.write((json.dumps(header) + "\n").encode())
        self._sync()
        self._next = time.monotonic() + CHUNK_S

    def _sync(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def flush(self) -> None:
        """Append the rows held to the journal (flushed and fsync'ed)."""
        for b in self.blocks[:-1]:
            self._fh.write(b.tobytes())
            self.rows += len(b)
        last = self.blocks[-1][: self.n]
        self._fh.write(last.tobytes())
        self.rows += len(last)
        self.blocks = [np.empty(BLOCK, DTYPE)]
        self.n = 0
        self._sync()
        self._next = time.monotonic() + CHUNK_S

    def push_samples(self, s: np.ndarray, t: np.ndarray, state: State) -> None:
        """Rows from the servo thread's samples (``ServoThread.samples()``, every axis) with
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
            b["axis"] = part["axis"]
            for dst, src in (("q_ref", "ref_q"), ("v_ref", "ref_v"), ("a_ref", "ref_a"),
                             ("j_ref", "ref_j"), ("s_ref", "ref_s"), ("q_cmp", "q_cmp"),
                             ("q", "meas"), ("error", "error"), ("tau", "tau"),
                             ("tau_ff", "tau_ff"), ("tau_p", "tau_p"), ("tau_i", "tau_i"),
                             ("tau_d", "tau_d"), ("link_acc", "link_acc"),
                             ("link_q", "link_q"), ("status", "tick_status"),
                             ("fresh", "fresh")):
                b[dst] = part[src]
            fault = part["mode"] == FAULT_MODE
            if state is State.FAULT:
                # rows of cycles before C latched the fault, read after the daemon's state
                # became FAULT: they still ran (torque on) in the state before
                b["state"] = np.where(fault, code, self._last_state)
            else:
                b["state"] = np.where(fault, STATE_CODES[State.FAULT], code)
            if m:
                self._last_state = int(b["state"][-1])
            b["latency_us"] = part["latency_ns"] * 1e-3
            self.n += m
            s, t = s[m:], t[m:]
        if time.monotonic() >= self._next:
            self.flush()

    def save(self) -> Path:
        """The recording itself from the journal (then removed)."""
        self.flush()
        self._fh.close()
        data, _ = read_journal(self.journal)
        if self.path.suffix == ".npz":
            arrays: dict[str, Any] = {name: data[name] for name in NAMES}
            np.savez(self.path, **arrays, units=np.array([f"{k}={v}" for k, v in UNITS.items()]),
                     states=np.array([s.value for s in State]), joints=np.array(self.joints))
        else:
            header = f"{CSV_JOINTS}{','.join(self.joints)}\n" + ",".join(NAMES)
            cols = np.column_stack([data[n].astype(float) for n in NAMES])
            np.savetxt(self.path, cols, delimiter=",", header=header, comments="", fmt="%.10g")
        self.journal.unlink()
        return self.path


def journal_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.name + JOURNAL)


def read_journal(path: str | Path) -> tuple[np.ndarray, tuple[str, ...]]:
    """The records of a journal and its joint names; a partly written last record (a crash)
    is left out."""
    from servo_rt.errors import InputError

    raw = Path(path).read_bytes()
    nl = raw.find(b"\n")
    try:
        header = json.loads(raw[:nl]) if nl > 0 else {}
    except ValueError:
        header = {}
    if header.get("format") != MAGIC:
        raise InputError(f"{path}: not a servo-rt recording journal")
    dt = np.dtype([tuple(f) for f in header["dtype"]])
    body = raw[nl + 1:]
    n = len(body) // dt.itemsize
    joints = tuple(str(j) for j in header.get("joints", ()))
    return np.frombuffer(body[: n * dt.itemsize], dtype=dt).copy(), joints


def load_joints(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Every joint's rows of a recording (either format, or the journal of a run that did not
    end cleanly), by joint name in the robot's order. A recording without an ``axis`` column
    (one joint, written before joints were recorded) is one joint named ``joint1``."""
    path = Path(path)
    if path.name.endswith(JOURNAL) or (not path.exists() and journal_path(path).exists()):
        j = path if path.name.endswith(JOURNAL) else journal_path(path)
        rows, names = read_journal(j)
        data = {n: rows[n] for n in rows.dtype.names or ()}
    elif path.suffix == ".npz":
        with np.load(path) as z:
            data = {k: z[k] for k in z.files if k not in ("units", "states", "joints")}
            names = tuple(str(x) for x in z["joints"]) if "joints" in z.files else ()
    else:
        with open(path, encoding="utf-8") as fh:
            first = fh.readline()
        names = ()
        if first.startswith(CSV_JOINTS):
            names = tuple(x for x in first[len(CSV_JOINTS):].strip().split(",") if x)
        table = np.genfromtxt(path, delimiter=",", names=True,
                              skip_header=1 if first.startswith("#") else 0)
        data = {n: np.atleast_1d(table[n]) for n in table.dtype.names or ()}
    if "axis" not in data:
        return {names[0] if names else "joint1": data}
    axis = data["axis"].astype(int)
    names = names or tuple(f"joint{i + 1}" for i in range(int(axis.max(initial=-1)) + 1))
    return {name: {k: v[axis == i] for k, v in data.items()} for i, name in enumerate(names)}


def load(path: str | Path, joint: str | None = None) -> dict[str, np.ndarray]:
    """One joint's rows of a recording (default: the first joint), as :func:`load_joints`."""
    from servo_rt.errors import InputError

    joints = load_joints(path)
    if joint is None:
        return next(iter(joints.values()))
    if joint not in joints:
        raise InputError(f"{path}: no joint {joint!r} in the recording (joints: "
                         f"{', '.join(joints)})")
    return joints[joint]
