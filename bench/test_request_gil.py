"""How long one C call of the control thread holds the GIL while it serves a large request
(the daemon's other Python threads wait for the GIL meanwhile: the mainline thread that turns
an EMCY into a FAULT command, the status readers; the C servo thread does not take it). Side
by side in one
run: the daemon's path check of a 1000-waypoint move (blocks of CHECK_BLOCK samples) against
the same check as one numpy evaluation over the whole path, and json.loads of a full request
(1000 waypoints, under the 64 KiB default line limit) against one of 10000 waypoints (what
the former limits, 1 MiB and 10000 waypoints, let in)."""
from __future__ import annotations

import json
import math
import sys
import time
import uuid
from dataclasses import replace
from typing import Any

import can
import numpy as np

from servo_rt.daemon.config import example_config_path, load_config
from servo_rt.daemon.protocol import MAX_WAYPOINTS, Waypoint, request_line
from servo_rt.daemon.runtime import Daemon, MoveOptions


def _longest_c_call(fn: Any) -> float:
    """The longest single call of a C function (builtin) made while ``fn()`` runs, in s."""
    stack: list[float] = []
    longest = 0.0

    def prof(frame: Any, event: str, arg: Any) -> None:
        nonlocal longest
        if event == "c_call":
            stack.append(time.perf_counter())
        elif event in ("c_return", "c_exception") and stack:
            longest = max(longest, time.perf_counter() - stack.pop())

    best = math.inf
    for _ in range(3):
        longest = 0.0
        sys.setprofile(prof)
        try:
            fn()
        finally:
            sys.setprofile(None)
        best = min(best, longest)
    return best


def _wall(fn: Any) -> float:
    """The shortest of three wall times of ``fn()``, in s."""
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def test_no_long_gil_hold_in_a_large_request(report) -> None:  # type: ignore[no-untyped-def]
    cfg = load_config(str(example_config_path()))
    channel = f"bench-{uuid.uuid4().hex}"
    cfg = replace(cfg, buses=(replace(cfg.bus, interface="virtual", channel=channel),),
                  telemetry=replace(cfg.telemetry, file=""))
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        d = Daemon(cfg, bus)
        n = MAX_WAYPOINTS
        wps = [Waypoint(2.0 * (1 - math.cos(math.pi * i / n)), T=0.003) for i in range(1, n + 1)]
        joint = d.joints[0]
        table = d.motion._plan(joint, None, (0.0, 0.0, 0.0, 0.0), 0.0, wps, MoveOptions()).table

        def whole_path() -> None:       # the check as one evaluation (before 2026-12-15)
            table.evaluate(np.linspace(table.t_start, table.t_end, 40 * len(table) + 1), 3)

        blocked = _longest_c_call(lambda: d.motion._check_path(table, wps, joint.limits))
        whole = _longest_c_call(whole_path)
        line = request_line("move", 1, waypoints=[{"q": 123.456789012345, "T": 0.0123456789}
                                                  for _ in range(n)])
        big = request_line("move", 1, waypoints=[{"q": 123.456789012345, "T": 0.0123456789}
                                                 for _ in range(10 * n)])
        # json.loads is one C scan (the profiler does not see the scanner object as a C call)
        small_loads, big_loads = _wall(lambda: json.loads(line)), _wall(lambda: json.loads(big))
    finally:
        bus.shutdown()
    report("request GIL holds", [
        (f"path check of {n} waypoints, in blocks (longest C call)", blocked * 1e6, "us"),
        ("the same check as one evaluation (baseline)", whole * 1e6, "us"),
        (f"json.loads of a {len(line) // 1024} KiB request line", small_loads * 1e6, "us"),
        (f"json.loads of a {len(big) // 1024} KiB line (baseline: the former limit)",
         big_loads * 1e6, "us"),
        ("loop period", 500.0, "us"),
    ], notes="the mainline thread (EMCY -> FAULT, events) waits for the GIL while one such "
             "call runs; the servo thread does not")
    assert blocked < whole and small_loads < big_loads
