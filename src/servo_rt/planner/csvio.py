"""Waypoint CSV files in, sampled trajectory CSV files out.

Input, one joint: header ``q,v,a,j,T`` (any column order, no other columns);
one row per waypoint; units rad, rad/s, rad/s^2, rad/s^3, s.  T is the time
from this waypoint to the next (ignored on the last row).  A cell that is
empty or ``invalid`` (any letter case) is unknown.

Input, several joints: header ``T`` plus ``<joint>.q,<joint>.v,<joint>.a,<joint>.j``
for each joint (joint names: letters, digits, ``_``, ``-``).  The joints share
the durations; each is planned on its own.

Output: ``t,q,v,a,j,s`` (s = snap, rad/s^4) for one joint, or ``t`` followed by
``<joint>.q, ... <joint>.s`` for each joint; with feed-forward a ``tau_ff``
(N*m) column, per joint ``<joint>.tau_ff``, last.
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from servo_rt.errors import InputError
from servo_rt.inputs import read_text
from servo_rt.planner.waypoints import Waypoint

FIELDS = ("q", "v", "a", "j")
_UNKNOWN = {"", "invalid"}
_JOINT = re.compile(r"^[A-Za-z0-9_\-]+$")


def _cell(text: str, where: str) -> float | None:
    s = text.strip()
    if s.lower() in _UNKNOWN:
        return None
    try:
        value = float(s)
    except ValueError:
        raise InputError(f"{where}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{where}: must be finite, got {text!r}")
    return value


def read_waypoints(path: str | Path) -> dict[str, list[Waypoint]]:
    """Waypoints per joint; a one-joint file gives the joint name ''."""
    path = Path(path)
    text = read_text(path)
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty file (need a header q,v,a,j,T)")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise InputError(f"{path}: duplicate column in header {','.join(header)}")
    if "T" not in header:
        raise InputError(f"{path}: missing column 'T' (header must be q,v,a,j,T)")
    joints: dict[str, dict[str, int]] = {}
    for col, name in enumerate(header):
        if name == "T":
            continue
        if name in FIELDS:
            joints.setdefault("", {})[name] = col
        elif "." in name and name.rsplit(".", 1)[1] in FIELDS and _JOINT.match(name.rsplit(".", 1)[0]):
            joint, field = name.rsplit(".", 1)
            joints.setdefault(joint, {})[field] = col
        else:
            raise InputError(f"{path}: unknown column {name!r} (expected q,v,a,j,T "
                             "or <joint>.q,<joint>.v,<joint>.a,<joint>.j,T)")
    if not joints:
        raise InputError(f"{path}: missing columns q,v,a,j")
    if "" in joints and len(joints) > 1:
        raise InputError(f"{path}: mixes plain q,v,a,j columns with <joint>.<field> columns")
    for joint, cols in joints.items():
        for field in FIELDS:
            if field not in cols:
                label = f"{joint}.{field}" if joint else field
                raise InputError(f"{path}: missing column {label!r}")
    t_col = header.index("T")
    out: dict[str, list[Waypoint]] = {j: [] for j in joints}
    data = rows[1:]
    for r, row in enumerate(data, start=1):
        where = f"{path} row {r}"
        if len(row) != len(header):
            raise InputError(f"{where}: has {len(row)} cells, the header has {len(header)}")
        T = _cell(row[t_col], f"{where}, column T")
        for joint, cols in joints.items():
            vals = {}
            for field in FIELDS:
                label = f"{joint}.{field}" if joint else field
                vals[field] = _cell(row[cols[field]], f"{where}, column {label}")
            if vals["q"] is None:
                label = f"{joint}.q" if joint else "q"
                raise InputError(f"{where}, column {label}: position is required")
            out[joint].append(Waypoint(vals["q"], vals["v"], vals["a"], vals["j"], T))
    return out


def write_csv_atomic(path: str | Path, header: Sequence[str], table: np.ndarray) -> None:
    """Write a numeric table with a header; the file appears whole or not at all."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=".servo-rt-",
                               suffix=".csv")
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(",".join(header) + "\n")
            np.savetxt(fh, table, delimiter=",", fmt="%.17g")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_trajectory(path: str | Path) -> tuple[list[str], np.ndarray]:
    """A trajectory CSV written by ``servo-rt plan`` (header, rows)."""
    path = Path(path)
    lines = read_text(path).splitlines()
    if not lines or not lines[0].strip():
        raise InputError(f"{path}: empty file (need a header t,q,v,a,j,s)")
    header = [h.strip() for h in next(csv.reader(lines[:1]))]
    if "t" not in header:
        raise InputError(f"{path}: missing column 't' (a trajectory CSV of servo-rt plan has "
                         "the header t,q,v,a,j,s)")
    if len(lines) < 2:
        raise InputError(f"{path}: no rows after the header")
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
    except ValueError:
        raise _bad_cell(path, header, lines) from None
    if data.shape[1] != len(header):
        raise _bad_cell(path, header, lines)
    return header, data


def _bad_cell(path: Path, header: list[str], lines: list[str]) -> InputError:
    """The first row or cell of a trajectory CSV that is not a number, by name."""
    for r, line in enumerate(lines[1:], start=1):
        cells = line.split(",")
        if len(cells) != len(header):
            return InputError(f"{path} row {r}: has {len(cells)} cells, the header has "
                              f"{len(header)}")
        for name, cell in zip(header, cells, strict=True):
            try:
                float(cell)
            except ValueError:
                return InputError(f"{path} row {r}, column {name}: not a number: "
                                  f"{cell.strip()!r}")
    return InputError(f"{path}: not a numeric table")
