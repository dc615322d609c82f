"""Checks of what a user hands servo-rt, before any work is done.

Every check raises :class:`~servo_rt.errors.InputError` with a message that names the
argument, file, row, key or object (the command line turns it into one line on stderr and
exit status 2, see :mod:`servo_rt.cli.main`). Nothing here writes or creates anything:

* files to read: :func:`input_file`, :func:`read_text` (missing, a folder, not UTF-8 or
  binary),
* paths to write: :func:`output_file`, :func:`output_dir` (the folder must exist, the suffix
  must be one the command writes, no folder is ever created here),
* numbers: :func:`positive`, :func:`non_negative`, :func:`int_range`,
* sizes: :func:`check_memory`, :func:`check_disk` (an estimate up front, refused with the
  estimate instead of a MemoryError half-way),
* configuration keys: :func:`unknown_key`, :func:`did_you_mean` (the one "did you mean"
  helper of every TOML reader: daemon, simulated drive, plant, sim).
"""
from __future__ import annotations

import difflib
import math
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

from servo_rt.errors import InputError

PLOT_HINT = "pip install 'servo-rt[plot]'"
#: what matplotlib writes by suffix (the formats of the Agg backend servo-rt uses)
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


# ---- configuration keys ------------------------------------------------------------------

def did_you_mean(given: str, known: Iterable[str]) -> str:
    """``"; did you mean 'kp'?"`` for the closest known name, or ``""``."""
    close = difflib.get_close_matches(given, [str(k) for k in known], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def unknown_key(src: str, path: str, known: Iterable[str]) -> InputError:
    """``src: path: unknown key; did you mean 'x'? (known here: ...)``.

    ``src`` is the file (or the object) and ``path`` the full key path, e.g.
    ``unknown_key("axis.toml", "axes[0].pid.kpp", ("kp", "ki", ...))``."""
    names = sorted(str(k) for k in known)
    key = path.rsplit(".", 1)[-1]
    prefix = f"{src}: " if src else ""
    return InputError(f"{prefix}{path}: unknown key{did_you_mean(key, names)} "
                      f"(known here: {', '.join(names)})")


# ---- files to read -----------------------------------------------------------------------

def input_file(where: str, path: str | os.PathLike[str]) -> Path:
    """An existing regular file (``where``: the argument, e.g. ``--config``)."""
    p = Path(path)
    label = f"{where} {p}" if where else str(p)
    if not p.exists():
        raise InputError(f"{label}: cannot read: no such file")
    if p.is_dir():
        raise InputError(f"{label}: is a folder, not a file")
    if not os.access(p, os.R_OK):
        raise InputError(f"{label}: cannot read: permission denied")
    return p


def decode_text(raw: bytes, label: str) -> str:
    """UTF-8 text without NUL bytes, else one line saying where the binary starts."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{label}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                         f"{exc.start}; a binary file?)") from None
    nul = text.find("\x00")
    if nul >= 0:
        raise InputError(f"{label}: a binary file, not text (NUL byte at offset {nul})")
    text = text.removeprefix("\ufeff")
    return text


def read_text(path: str | os.PathLike[str], where: str = "") -> str:
    """The whole file as text; InputError for a missing, unreadable or binary file."""
    p = input_file(where, path)
    label = f"{where} {p}" if where else str(p)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{label}: cannot read: {exc.strerror or exc}") from None
    return decode_text(raw, label)


# ---- paths to write ----------------------------------------------------------------------

def output_file(where: str, path: str | os.PathLike[str],
                suffixes: tuple[str, ...] | None = None) -> Path:
    """A file that can be written: its folder exists and is writable, it is not a folder,
    and (with ``suffixes``) its name ends in one of them. Creates nothing."""
    p = Path(path)
    label = f"{where} {p}" if where else str(p)
    if not p.name or str(path).endswith(os.sep):
        raise InputError(f"{label}: expected a file name, got a folder")
    if p.is_dir():
        raise InputError(f"{label}: is a folder, not a file")
    if suffixes is not None and p.suffix not in suffixes:
        raise InputError(f"{label}: unsupported file type {p.suffix or '(no suffix)'!r} "
                         f"(use {' or '.join(suffixes)})")
    parent = p.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise InputError(f"{label}: folder {parent} {what} (servo-rt creates no folders "
                         "for output files)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{label}: folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise InputError(f"{label}: not writable")
    return p


def output_dir(where: str, path: str | os.PathLike[str]) -> Path:
    """A folder to write into: it exists, or its parent does (then the command makes it, one
    level, once its results are ready). Creates nothing."""
    p = Path(path)
    label = f"{where} {p}" if where else str(p)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"{label}: is a file, not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"{label}: folder is not writable")
        return p
    parent = p.absolute().parent
    if not parent.is_dir():
        raise InputError(f"{label}: folder {p.parent} does not exist (servo-rt makes only the "
                         "last folder of an output path)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{label}: cannot make the folder: {p.parent} is not writable")
    return p


# ---- numbers -----------------------------------------------------------------------------

def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def positive(where: str, value: float, unit: str = "s") -> float:
    """A finite number > 0 (durations, periods, timeouts)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{where}: must be a finite number > 0{_unit(unit)}, got {value!r}")
    return float(value)


def non_negative(where: str, value: float, unit: str = "s") -> float:
    """A finite number >= 0."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise InputError(f"{where}: must be a finite number >= 0{_unit(unit)}, got {value!r}")
    return float(value)


def int_range(where: str, value: int, lo: int, hi: int) -> int:
    """An integer in lo..hi."""
    if not lo <= value <= hi:
        raise InputError(f"{where}: must be {lo}..{hi}, got {value}")
    return value


# ---- sizes -------------------------------------------------------------------------------

def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"  # pragma: no cover


def available_memory() -> int:
    """Bytes of memory available to a new allocation (MemAvailable), else the RAM size."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (OSError, ValueError):  # pragma: no cover - not Linux
        return 1 << 34


def check_memory(where: str, count: float, bytes_each: float, what: str = "samples",
                 hint: str = "") -> None:
    """Refuse up front (with the estimate) what would need more memory than is available."""
    need = float(count) * float(bytes_each)
    avail = available_memory()
    if not math.isfinite(need) or need > avail:
        extra = f"; {hint}" if hint else ""
        raise InputError(f"{where}: would need {count:.3g} {what} x {bytes_each:g} B = "
                         f"{human_bytes(need)} of memory, more than the "
                         f"{human_bytes(avail)} available{extra}")


def check_disk(where: str, path: Path, nbytes: float) -> None:
    """Refuse up front a file that would not fit on its file system."""
    try:
        free = shutil.disk_usage(path.parent if str(path.parent) else ".").free
    except OSError:
        return
    if nbytes > free:
        raise InputError(f"{where} {path}: would be about {human_bytes(nbytes)}, more than the "
                         f"{human_bytes(free)} free there")
