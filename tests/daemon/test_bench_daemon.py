"""servo-rt bench daemon's report (no daemon run here: tests/e2e and bench/ run it): the
typical-second p99, the ratios and the goal line, the samples file, the stream's waypoints."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.bench.daemon_jitter import (
    STALL_TIMEOUT_S,
    DaemonBenchReport,
    Row,
    _stats,
    stall_tolerant,
    stream_waypoint,
    typical_p99,
)

PERIOD = 0.0005
PER_S = 2000


def _quiet_with_burst(rng: np.random.Generator, seconds: int, burst: range) -> np.ndarray:
    x = rng.uniform(15e3, 30e3, seconds * PER_S)           # ns: quiet ticks 15..30 us
    for s in burst:                                        # a stall burst: 20 % at 2 ms
        idx = s * PER_S + rng.choice(PER_S, PER_S // 5, replace=False)
        x[idx] = 2e6
    return x.astype(np.int64)


def test_typical_p99_ignores_a_burst_that_sets_the_runs_p99() -> None:
    rng = np.random.default_rng(1)
    x = _quiet_with_burst(rng, 30, range(10, 14))          # 4 s of 30 are stalled
    whole = float(np.percentile(x, 99)) / 1e3
    typ = typical_p99(x, PERIOD)
    per_s = [np.percentile(x[i * PER_S:(i + 1) * PER_S], 99) / 1e3 for i in range(30)]
    assert typ == pytest.approx(float(np.median(per_s)))
    assert whole > 1000.0                                  # the burst owns the run's p99
    assert 29.0 < typ < 30.0                               # a quiet second's p99


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 8 * PER_S), st.floats(0.1, 3.0))
def test_typical_p99_is_the_median_of_window_p99s(n: int, window_s: float) -> None:
    x = np.random.default_rng(n).integers(0, 10**6, n)
    w = round(window_s / PERIOD)
    got = typical_p99(x, PERIOD, window_s)
    k = n // w
    if k < 3:
        assert math.isnan(got)
        return
    ref = np.median([np.percentile(x[i * w:(i + 1) * w] / 1e3, 99) for i in range(k)])
    assert got == pytest.approx(ref, rel=1e-12)


def _report(bare: np.ndarray, fast: np.ndarray, py: np.ndarray) -> DaemonBenchReport:
    def row(name: str, x: np.ndarray) -> Row:
        return Row(name, _stats(x), "SCHED_FIFO 80", samples_ns=x,
                   typical_p99_us=typical_p99(x, PERIOD))

    rows = [row("bare C", bare), row("servo thread, GIL hog start", fast),
            row("servo thread, GIL hog SYNC out", fast + 20_000),
            row("servo thread start", py)]
    return DaemonBenchReport(PERIOD, 30.0, 30.0, rows, [], [], {}, {}, {"cpus": 2},
                             goal_row="servo thread, GIL hog")


def test_goal_is_judged_on_the_goal_row_and_says_the_typical_second(tmp_path) -> None:
    rng = np.random.default_rng(2)
    bare = _quiet_with_burst(rng, 30, range(0))
    fast = _quiet_with_burst(rng, 30, range(5, 9))         # stalled while the C path ran
    py = (bare * 4).astype(np.int64)
    rep = _report(bare, fast, py)
    g, ok = rep.goal()
    assert g == pytest.approx(rep.latency[1].stats.p99_us / rep.latency[0].stats.p99_us)
    assert not ok
    r = rep.ratios()
    assert r["servo thread, GIL hog start"]["p99 1s"] == pytest.approx(1.0, abs=0.05)
    assert r["servo thread start"]["p99 1s"] == pytest.approx(4.0, rel=1e-6)
    text = rep.table()
    assert "NOT met" in text and "p99 of a typical second: 1.0" in text
    path = tmp_path / "s.npz"
    rep.write_samples(path)
    z = np.load(path)
    assert np.array_equal(z["latency/servo thread, GIL hog start"], fast)
    rep2 = _report(bare, bare, py)
    assert rep2.goal() == (1.0, True) and "-> met" in rep2.table()
    # the SYNC-out goal: 20 us later than the bare loop's 30 us p99 is 1.67x, above 1.5x
    gs, oks = rep2.sync_goal()
    assert gs == pytest.approx(rep2.latency[2].stats.p99_us / rep2.latency[0].stats.p99_us)
    assert 1.5 < gs < 1.8 and not oks


def test_regular_stream_waypoints_carry_the_exact_derivatives() -> None:
    """Waypoints i % 4 in (2, 3) carry v, a, j of q(t) = q0 + amp (1 - cos(w t)): checked
    against central differences of q itself; i % 4 in (0, 1) are singular (q only)."""
    q0, amp, f, dt = 1.0, 20.0, 0.5, 0.05
    h = 1e-4

    def q(t: float) -> float:
        return q0 + amp * (1 - math.cos(2 * math.pi * f * t))

    for i in range(12):
        wp = stream_waypoint(i, q0, amp, f, dt)
        t = (i + 1) * dt
        assert wp["q"] == pytest.approx(q(t), rel=1e-14) and wp["T"] == dt
        if i % 4 < 2:
            assert set(wp) == {"q", "T"}
            continue
        v = (q(t + h) - q(t - h)) / (2 * h)
        a = (q(t + h) - 2 * q(t) + q(t - h)) / h**2
        j = (q(t + 2 * h) - 2 * q(t + h) + 2 * q(t - h) - q(t - 2 * h)) / (2 * h**3)
        assert wp["v"] == pytest.approx(v, rel=1e-6, abs=1e-6)
        assert wp["a"] == pytest.approx(a, rel=1e-4, abs=1e-4)
        assert wp["j"] == pytest.approx(j, rel=1e-2, abs=2e-2)


def test_the_benchmark_rides_out_a_vm_stall_with_the_example_config() -> None:
    from dataclasses import replace

    from servo_rt.daemon.config import example_config_path, load_config
    cfg = load_config(str(example_config_path()))
    assert cfg.loop.overrun == "catch-up" and cfg.loop.overrun_fault_after > 0
    b = stall_tolerant(cfg)
    assert (b.loop.overrun, b.loop.overrun_fault_after) == ("skip", 0)
    assert cfg.loop.feedback_timeout_ticks * cfg.loop.period_s < STALL_TIMEOUT_S
    assert b.loop.feedback_timeout_ticks * b.loop.period_s == pytest.approx(STALL_TIMEOUT_S)
    assert cfg.axes[0].sync_timeout_s < STALL_TIMEOUT_S          # 0: the drive's 20 periods
    for ax in b.axes:
        assert ax.sync_timeout_s == ax.heartbeat_timeout_s == STALL_TIMEOUT_S
    assert b.loop.period_s == cfg.loop.period_s and b.bus == cfg.bus
    # a configuration with longer timeouts keeps its own
    long = replace(cfg, axes=tuple(replace(ax, sync_timeout_s=2.0, heartbeat_timeout_s=3.0)
                                   for ax in cfg.axes))
    assert [(a.sync_timeout_s, a.heartbeat_timeout_s) for a in stall_tolerant(long).axes] \
        == [(2.0, 3.0)] * len(cfg.axes)
