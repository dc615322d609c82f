"""Python side of csrc/rtloop.c: the periodic loop's C state, its statistics, real-time set-up.

:class:`RtLoop` owns one ``srt_rtloop`` (deadlines, overrun policy, four histograms of 1 us
bins) and optional numpy arrays that receive every tick's wake latency, start latency, cycle
time and work time (ns). The C calls release the GIL; the sleep happens inside C.

The real-time helpers never raise for "not permitted": they return a warning text that names
what was refused and what to grant, and log it, so that a daemon on a developer machine runs
(with worse latency) and says why.
"""
from __future__ import annotations

import errno as errno_mod
import logging
import os
from dataclasses import asdict, dataclass
from typing import Self

import numpy as np

from servo_rt import _core
from servo_rt.errors import CoreError, InputError

ffi = _core.ffi
lib = _core.lib
log = logging.getLogger("servo_rt.daemon")

POLICIES = {"skip": 0, "catch-up": 1}
HIST_NAMES = ("wake", "start", "cycle", "work")
SCHED_NAMES = {0: "SCHED_OTHER", 1: "SCHED_FIFO", 2: "SCHED_RR", 3: "SCHED_BATCH",
               5: "SCHED_IDLE", 6: "SCHED_DEADLINE"}


def _check(func: str, rc: int) -> int:
    if rc < 0:
        raise CoreError(func, rc)
    return rc


@dataclass(frozen=True)
class LatencyStats:
    """Distribution of one timing quantity, in microseconds."""

    n: int
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    mean_us: float
    min_us: float

    @classmethod
    def from_samples(cls, ns: np.ndarray) -> LatencyStats:
        x = np.asarray(ns, dtype=np.float64)
        if x.size == 0:
            return cls(0, *(float("nan"),) * 6)
        p50, p99, p999 = np.quantile(x, [0.5, 0.99, 0.999], method="inverted_cdf")  # nearest rank
        return cls(int(x.size), p50 / 1e3, p99 / 1e3, p999 / 1e3, float(x.max()) / 1e3,
                   float(x.mean()) / 1e3, float(x.min()) / 1e3)

    @classmethod
    def from_hist(cls, h) -> LatencyStats:
        n = int(h.count)
        if n == 0:
            return cls(0, *(float("nan"),) * 6)
        out = ffi.new("int64_t *")
        q = []
        for p in (0.5, 0.99, 0.999):
            _check("srt_hist_quantile", lib.srt_hist_quantile(h, p, out))
            q.append(out[0] / 1e3)
        return cls(n, q[0], q[1], q[2], h.max_ns / 1e3, h.sum_ns / n / 1e3, h.min_ns / 1e3)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def ring_in_order(buf: np.ndarray, n: int) -> np.ndarray:
    """The last min(n, len(buf)) samples of a ring that sample k (0-based) went to at
    k % len(buf), oldest first (a copy)."""
    cap = len(buf)
    if n <= cap:
        return buf[:n].copy()
    i = n % cap
    return np.concatenate([buf[i:], buf[:i]])


class RtLoop:
    """One ``srt_rtloop``: absolute deadlines every ``period_s`` on CLOCK_MONOTONIC.

    ``record`` > 0 attaches sample arrays of that many ticks (a ring: the last ``record``
    ticks are kept). ``policy`` is ``"skip"`` (a late loop drops the deadlines it missed and
    runs the latest one now) or ``"catch-up"`` (every deadline runs, late ones back to back).
    """

    def __init__(self, period_s: float, policy: str = "skip", *, record: int = 0,
                 bin_ns: int = 1000) -> None:
        if policy not in POLICIES:
            raise InputError(f"overrun policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
        if not (period_s > 0 and period_s <= 1.0):
            raise InputError(f"period_s: must be in (0, 1] s, got {period_s!r}")
        if record < 0:
            raise InputError(f"record: must be >= 0 ticks, got {record}")
        self.period_s = float(period_s)
        self.period_ns = round(period_s * 1e9)
        self.policy = policy
        self._c = ffi.new("srt_rtloop *")
        self._timing = ffi.new("srt_tick_timing *")
        _check("srt_rtloop_init", lib.srt_rtloop_init(self._c, self.period_ns, POLICIES[policy],
                                                      bin_ns))
        self.record = int(record)
        self.buffers = {name: np.zeros(self.record, dtype=np.int64) for name in HIST_NAMES}
        if self.record:
            ptrs = [ffi.cast("int64_t *", ffi.from_buffer(self.buffers[n])) for n in HIST_NAMES]
            _check("srt_rtloop_set_buffers",
                   lib.srt_rtloop_set_buffers(self._c, *ptrs, self.record))

    # ---- the loop (called from the loop thread) ------------------------------------------
    @property
    def cdata(self):
        return self._c

    @property
    def timing(self):
        return self._timing

    def start(self) -> None:
        _check("srt_rtloop_start", lib.srt_rtloop_start(self._c))

    def wait(self, prev_start_ns: int = 0) -> int:
        """Sleep to the next deadline; returns its index k (control time = k * period_s)."""
        rc = lib.srt_rtloop_wait(self._c, prev_start_ns, self._timing)
        if rc < 0:
            raise CoreError("srt_rtloop_wait", rc)
        return int(self._timing.index)

    def finish(self, last_start_ns: int = 0) -> None:
        if self._c.running:
            _check("srt_rtloop_finish", lib.srt_rtloop_finish(self._c, last_start_ns))

    def bare(self, n: int) -> None:
        """The benchmark baseline: n ticks of an empty C loop on the calling thread."""
        if n <= 0:
            raise InputError(f"n: must be > 0 ticks, got {n}")
        _check("srt_rt_bare_loop", lib.srt_rt_bare_loop(self.period_ns, n, self._c))

    # ---- statistics (any thread) -----------------------------------------------------------
    @property
    def ticks(self) -> int:
        return int(self._c.ticks)

    @property
    def overruns(self) -> int:
        return int(self._c.overruns)

    @property
    def missed(self) -> int:
        return int(self._c.missed)

    def samples(self, name: str) -> np.ndarray:
        """Recorded samples (ns) of one quantity in tick order (the last ``record`` ticks).

        ``cycle``: the first tick has none; ``start``/``work``/``cycle`` of the newest tick
        appear after the next wait (or :meth:`finish`)."""
        if name not in self.buffers:
            raise KeyError(name)
        n = self.ticks
        if self.record == 0 or n == 0:
            return np.zeros(0, dtype=np.int64)
        buf = self.buffers[name]
        if name != "wake" and self._c.running:
            n -= 1  # the newest tick's start/work/cycle are not known yet
        out = ring_in_order(buf, n)
        if name == "cycle" and n <= self.record:
            out = out[1:]
        return out

    def stats(self, name: str) -> LatencyStats:
        """From the histogram (every tick since start, 1 us resolution, exact max)."""
        if name not in HIST_NAMES:
            raise KeyError(name)
        return LatencyStats.from_hist(ffi.addressof(self._c, name))

    def snapshot(self) -> dict[str, object]:
        """Counters and latency figures for `status` (JSON-ready)."""
        return {
            "period_s": self.period_s,
            "policy": self.policy,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "missed": self.missed,
            "wake_latency_us": _rounded(self.stats("wake")),
            "start_latency_us": _rounded(self.stats("start")),
            "cycle_us": _rounded(self.stats("cycle")),
            "work_us": _rounded(self.stats("work")),
        }


def _rounded(s: LatencyStats) -> dict[str, float]:
    return {"p50": round(s.p50_us, 1), "p99": round(s.p99_us, 1), "p999": round(s.p999_us, 1),
            "max": round(s.max_us, 1), "mean": round(s.mean_us, 1)}


# ---- real-time set-up ----------------------------------------------------------------------

@dataclass(frozen=True)
class RtSettings:
    """What the loop thread asks for; every refusal is a warning, not an error."""

    priority: int = 0            # SCHED_FIFO priority 1..99; 0: stay SCHED_OTHER
    cpu: int = -1                # pin to this CPU; -1: no affinity
    mlockall: bool = False       # lock current and future memory (process-wide)
    prefault_stack: int = 65536  # bytes of stack touched before the loop starts


def _why(err: int) -> str:
    name = errno_mod.errorcode.get(err, str(err))
    return f"{name}: {os.strerror(err)}" if err else "unknown error"


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE); returns a warning text if refused."""
    rc = lib.srt_rt_mlockall(lib.SRT_MLOCK_CURRENT | lib.SRT_MLOCK_FUTURE)
    if rc == 0:
        return None
    err = ffi.errno
    msg = (f"mlockall refused ({_why(err)}): memory may be paged out under the loop; "
           "grant CAP_IPC_LOCK or raise RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity)")
    log.warning("%s", msg)
    return msg


class CpuDmaLatency:
    """Hold /dev/cpu_dma_latency at ``us`` (0: no deep C-states) while open, as cyclictest does.

    The kernel honours the request only while the file stays open; :meth:`close` ends it.
    ``warning`` says why it could not be set (then nothing is held)."""

    PATH = "/dev/cpu_dma_latency"

    def __init__(self, us: int = 0) -> None:
        self.warning: str | None = None
        self._fd: int | None = None
        try:
            fd = os.open(self.PATH, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            self.warning = (f"{self.PATH} not set ({_why(exc.errno or 0)}): CPUs may enter deep "
                            "idle states and wake-up latency grows")
            log.warning("%s", self.warning)
            return
        try:
            os.write(fd, int(us).to_bytes(4, "little", signed=True))
        except OSError as exc:
            os.close(fd)
            self.warning = f"{self.PATH} not set ({_why(exc.errno or 0)})"
            log.warning("%s", self.warning)
            return
        self._fd = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def unlock_memory() -> None:
    lib.srt_rt_munlockall()


def set_thread_fifo(priority: int) -> str | None:
    """SCHED_FIFO for the calling thread; 0 returns it to SCHED_OTHER. Warning text if refused."""
    if not 0 <= priority <= 99:
        raise InputError(f"rt priority: must be 0..99, got {priority}")
    rc = lib.srt_rt_set_fifo(priority)
    if rc == 0:
        return None
    err = ffi.errno
    msg = (f"SCHED_FIFO priority {priority} refused ({_why(err)}): the loop runs SCHED_OTHER "
           "and its latency will suffer; grant CAP_SYS_NICE or RLIMIT_RTPRIO >= "
           f"{priority} (systemd: LimitRTPRIO={priority})")
    log.warning("%s", msg)
    return msg


def set_thread_cpu(cpu: int) -> str | None:
    """Pin the calling thread to one CPU; warning text if refused or absent."""
    rc = lib.srt_rt_set_affinity(cpu)
    if rc == 0:
        return None
    err = ffi.errno if rc == lib.SRT_E_SYS else errno_mod.EINVAL
    avail = sorted(os.sched_getaffinity(0))
    msg = (f"CPU affinity {cpu} refused ({_why(err)}): the loop thread may migrate; "
           f"CPUs available to this process: {avail}")
    log.warning("%s", msg)
    return msg


def other_cpus(cpu: int) -> set[int]:
    """The CPUs this process may use, without ``cpu`` (empty if that is the only one)."""
    return set(os.sched_getaffinity(0)) - {cpu}


def keep_off_cpu(cpu: int) -> str | None:
    """Move the calling thread (and the threads it creates from now on) off ``cpu``, which
    the loop thread gets to itself; warning text if that is not possible."""
    rest = other_cpus(cpu)
    if not rest:
        return (f"CPU {cpu} is the only CPU of this process: the loop thread shares it with "
                f"the daemon's other threads")
    try:
        os.sched_setaffinity(0, rest)
    except OSError as exc:
        return f"could not keep the daemon's other threads off CPU {cpu}: {exc}"
    return None


def thread_sched() -> tuple[str, int]:
    """(policy name, priority) of the calling thread."""
    pol = ffi.new("int32_t *")
    prio = ffi.new("int32_t *")
    _check("srt_rt_get_sched", lib.srt_rt_get_sched(pol, prio))
    return SCHED_NAMES.get(pol[0], str(pol[0])), int(prio[0])


def apply_thread_rt(settings: RtSettings) -> list[str]:
    """Apply ``settings`` to the calling thread (and mlockall to the process); the warnings."""
    warnings: list[str] = []
    if settings.mlockall:
        w = lock_memory()
        if w:
            warnings.append(w)
    if settings.cpu >= 0:
        w = set_thread_cpu(settings.cpu)
        if w:
            warnings.append(w)
    if settings.priority > 0:
        w = set_thread_fifo(settings.priority)
        if w:
            warnings.append(w)
    if settings.prefault_stack:
        lib.srt_rt_prefault_stack(min(settings.prefault_stack, 262144))
    return warnings
