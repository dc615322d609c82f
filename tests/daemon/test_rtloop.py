"""The C loop (csrc/rtloop.c): histogram against numpy, overrun policies, RT helpers.

No assertion on how long anything took: only on counts, orders and lower bounds that a sleep
guarantees (clock_nanosleep never returns before its deadline; time.sleep(x) sleeps >= x)."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.daemon.rt import RtLoop, ffi, lib, set_thread_fifo, thread_sched
from servo_rt.errors import InputError


def _hist(values: list[int], bin_ns: int):
    h = ffi.new("srt_hist *")
    assert lib.srt_hist_init(h, bin_ns) == 0
    for v in values:
        lib.srt_hist_add(h, v)
    return h


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=-10_000, max_value=6_000_000), min_size=1, max_size=300),
       st.sampled_from([0.0, 0.25, 0.5, 0.9, 0.99, 0.999, 1.0]),
       st.sampled_from([1, 1000, 1500]))
def test_hist_quantile_matches_nearest_rank(values, p, bin_ns):
    h = _hist(values, bin_ns)
    out = ffi.new("int64_t *")
    assert lib.srt_hist_quantile(h, p, out) == 0
    x = np.sort(np.array(values))
    n = len(x)
    mx = int(x[-1])
    if p >= 1.0:
        assert out[0] == mx
        return
    rank = max(1, math.ceil(p * n))
    ref = int(x[rank - 1])                       # the nearest-rank sample
    ref_bin = max(ref, 0) // bin_ns
    if ref_bin >= 4096:
        expect = mx                              # in the overflow: the exact max
    else:
        expect = min((ref_bin + 1) * bin_ns, mx)  # upper edge of its bin, never above max
    assert out[0] == expect
    assert h.count == n and h.min_ns == int(x[0]) and h.max_ns == mx
    assert h.overflow == int(np.sum(np.maximum(x, 0) // bin_ns >= 4096))


def test_hist_rejects_bad_arguments():
    h = ffi.new("srt_hist *")
    assert lib.srt_hist_init(h, 0) == lib.SRT_E_ARG
    assert lib.srt_hist_init(h, 1000) == 0
    out = ffi.new("int64_t *")
    assert lib.srt_hist_quantile(h, 0.5, out) == 0 and out[0] == 0   # empty
    assert lib.srt_hist_quantile(h, 1.5, out) == lib.SRT_E_ARG
    assert lib.srt_hist_quantile(h, float("nan"), out) == lib.SRT_E_ARG


def test_bare_loop_counts_and_wake_never_early():
    n = 200
    loop = RtLoop(0.0005, record=n)
    loop.bare(n)
    assert loop.ticks == n
    c = loop.cdata
    assert c.wake.count == n and c.start.count == n and c.work.count == n
    assert c.cycle.count == n - 1
    wake = loop.samples("wake")
    assert wake.shape == (n,) and (wake >= 0).all()     # TIMER_ABSTIME never wakes early
    # bare loop: start == wake, so the start latency samples equal the wake ones
    assert np.array_equal(loop.samples("start"), wake)
    cyc = loop.samples("cycle")
    assert cyc.shape == (n - 1,)
    # a cycle spans at least the distance of its deadlines minus the previous latency
    assert (cyc + wake[:-1] >= 500_000).all()
    # every deadline ran, in order, and either on time or counted late
    assert loop.overruns == c.overruns and loop.missed >= 0
    assert c.next_index == n + loop.missed


def test_an_early_wake_up_spins_to_the_deadline():
    """With wake_early_ns the loop sleeps to D_k - wake_early_ns and spins: a tick never
    starts before its deadline, and the waits whose early wake-up came after D_k are counted
    (fewer than all: the loop sleeps 0.4 ms less than it would)."""
    n, early = 200, 400_000
    loop = RtLoop(0.001, record=n)
    c = loop.cdata
    assert lib.srt_rtloop_set_wake_early(c, -1) == lib.SRT_E_ARG
    assert lib.srt_rtloop_set_wake_early(c, 500_000) == lib.SRT_E_ARG     # >= period / 2
    assert lib.srt_rtloop_set_wake_early(c, early) == 0
    c.early_late = 7
    loop.start()
    assert c.wake_early_ns == early and c.early_late == 0
    for _ in range(n):
        loop.wait()
        t = loop.timing
        assert t.wake_ns >= t.deadline_ns and t.latency_ns == t.wake_ns - t.deadline_ns
    loop.finish()
    assert (loop.samples("wake") >= 0).all()
    assert c.early_late < n


def test_wait_before_start_is_a_state_error():
    loop = RtLoop(0.001)
    assert lib.srt_rtloop_wait(loop.cdata, 0, ffi.NULL) == lib.SRT_E_STATE
    assert lib.srt_rtloop_init(loop.cdata, 0, 0, 1000) == lib.SRT_E_ARG
    assert lib.srt_rtloop_init(loop.cdata, 1000, 7, 1000) == lib.SRT_E_ARG


def _late_tick(policy: str, late_periods: float):
    """Start, one tick, then a tick whose work takes `late_periods` periods."""
    period = 0.0005
    loop = RtLoop(period, policy, record=16)
    loop.start()
    k0 = loop.wait()
    first = loop.timing.overrun
    time.sleep(late_periods * period)          # the work overruns: sleeps at least this long
    k1 = loop.wait(time.monotonic_ns())
    t = loop.timing
    res = (k0, first, k1, int(t.overrun), int(t.missed), int(t.latency_ns))
    loop.finish(time.monotonic_ns())
    return loop, res


def test_skip_policy_drops_missed_deadlines():
    loop, (k0, _, k1, overrun, missed, lat) = _late_tick("skip", 3.5)
    assert overrun == 1
    # the work began after deadline 0 and took >= 3.5 periods: >= 2.5 periods past deadline 1
    assert missed >= 2
    assert k1 == k0 + 1 + missed              # runs the latest passed deadline
    assert loop.missed == missed and loop.overruns >= 1
    assert 0 <= lat                           # latency is relative to the deadline it runs
    assert lib.srt_rtloop_finish(loop.cdata, 0) == lib.SRT_E_STATE  # already finished


def test_catch_up_policy_keeps_every_deadline():
    loop, (k0, _, k1, overrun, missed, lat) = _late_tick("catch-up", 3.5)
    assert overrun == 1 and missed == 0 and k1 == k0 + 1
    assert lat >= 2.5 * 500_000               # >= 2.5 periods past deadline 1 (see above)
    assert loop.missed == 0


def test_start_latency_and_work_come_from_the_caller():
    loop = RtLoop(0.0005, record=8)
    loop.start()
    loop.wait()
    deadline = loop.timing.deadline_ns
    time.sleep(0.0001)
    start = time.monotonic_ns()               # "the GIL came back now" (>= 100 us after wake)
    loop.wait(start)
    assert loop.samples("start")[0] == start - deadline
    assert loop.samples("start")[0] >= loop.samples("wake")[0] + 100_000
    assert loop.samples("work")[0] >= 0
    loop.finish()


def test_ring_buffer_keeps_the_last_ticks_in_order():
    loop = RtLoop(0.0002, record=5)
    loop.bare(12)
    w = loop.samples("wake")
    assert w.shape == (5,)
    assert np.array_equal(w, np.array([loop.buffers["wake"][i % 5] for i in range(7, 12)]))


def test_bad_python_arguments():
    with pytest.raises(InputError, match="overrun policy"):
        RtLoop(0.0005, "sometimes")
    with pytest.raises(InputError, match="period_s"):
        RtLoop(0.0)
    with pytest.raises(InputError, match="n: must be > 0"):
        RtLoop(0.0005).bare(0)


def test_rt_helpers_return_codes():
    assert lib.srt_rt_set_fifo(100) == lib.SRT_E_ARG
    assert lib.srt_rt_set_fifo(-1) == lib.SRT_E_ARG
    assert lib.srt_rt_set_affinity(-1) == lib.SRT_E_ARG
    assert lib.srt_rt_mlockall(0) == lib.SRT_E_ARG
    assert lib.srt_rt_mlockall(8) == lib.SRT_E_ARG
    assert lib.srt_rt_prefault_stack(300_000) == lib.SRT_E_ARG
    assert lib.srt_rt_prefault_stack(65536) == 0


def test_fifo_on_a_thread_only_and_back():
    seen: dict[str, object] = {}

    def body() -> None:
        seen["warn"] = set_thread_fifo(10)
        seen["sched"] = thread_sched()
        seen["back"] = set_thread_fifo(0)
        seen["after"] = thread_sched()

    main_before = thread_sched()
    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert thread_sched() == main_before       # the main thread is untouched
    if seen["warn"] is None:                   # permitted here
        assert seen["sched"] == ("SCHED_FIFO", 10)
    else:                                      # refused: a clear warning, still SCHED_OTHER
        assert "SCHED_FIFO priority 10 refused" in str(seen["warn"])
        assert seen["sched"][0] == "SCHED_OTHER"
    assert seen["back"] is None and seen["after"] == ("SCHED_OTHER", 0)


def test_keep_off_cpu_moves_the_calling_thread_and_its_children_off_that_cpu() -> None:
    """[loop] cpu: the daemon's other threads keep off the loop's CPU (run in a thread of its
    own so that the test process keeps its affinity)."""
    import os
    import threading

    from servo_rt.daemon.rt import keep_off_cpu, other_cpus

    cpus = sorted(os.sched_getaffinity(0))
    target = cpus[-1]
    seen: dict[str, object] = {}

    def child() -> None:
        seen["child"] = os.sched_getaffinity(0)

    def body() -> None:
        seen["warning"] = keep_off_cpu(target)
        seen["self"] = os.sched_getaffinity(0)
        t = threading.Thread(target=child)
        t.start()
        t.join()

    th = threading.Thread(target=body)
    th.start()
    th.join()
    if len(cpus) == 1:
        assert "only CPU" in str(seen["warning"]) and seen["self"] == set(cpus)
    else:
        assert seen["warning"] is None
        assert seen["self"] == seen["child"] == set(cpus) - {target} == other_cpus(target)
    assert os.sched_getaffinity(0) == set(cpus)      # this thread untouched
