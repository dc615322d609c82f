"""Planner throughput: segments per second, beside scipy building the same septics."""
from __future__ import annotations

import itertools
import time

import numpy as np
from scipy.interpolate import BPoly

from servo_rt.planner import OnlinePlanner, Waypoint

N = 4000


def stream(singular_every: int, seed: int = 1) -> list[Waypoint]:
    rng = np.random.default_rng(seed)
    wps = [Waypoint(0.0, 0.0, 0.0, 0.0, 0.1)]
    for i in range(1, N + 1):
        q = float(rng.uniform(-1, 1))
        T = float(rng.uniform(0.05, 0.5))
        if singular_every and i % singular_every == 0:
            wps.append(Waypoint(q, None, None, None, T))
        else:
            wps.append(Waypoint(q, *map(float, rng.uniform(-1, 1, 3)), T))
    return wps


def segments_per_second(wps: list[Waypoint]) -> tuple[float, int]:
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        p = OnlinePlanner(wps[0])
        n = 0
        for w in wps[1:]:
            n += len(p.push(w))
        n += len(p.finish())
        best = max(best, n / (time.perf_counter() - t0))
    return best, n


def bpoly_per_second(wps: list[Waypoint]) -> float:
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        for a, b in itertools.pairwise(wps):
            BPoly.from_derivatives([0.0, a.T], [[a.q, a.v, a.a, a.j], [b.q, b.v, b.a, b.j]])
        best = max(best, (len(wps) - 1) / (time.perf_counter() - t0))
    return best


def test_planner_throughput(benchmark, report) -> None:
    regular = stream(0)
    case1, n1 = segments_per_second(regular)
    scipy_rate = bpoly_per_second(regular)
    mixed, n2 = segments_per_second(stream(2))  # every other waypoint singular (Case II)
    double, n3 = segments_per_second(stream(0, 2)[:1] + [
        Waypoint(w.q, None, None, None, w.T) if i % 3 else w
        for i, w in enumerate(stream(0, 2)[1:])])  # two singular in a row (Case III)
    benchmark(lambda: OnlinePlanner(regular[0]).push(regular[1]))
    report("planner", [
        ("Case I (septic) stream", case1, "segments/s"),
        ("scipy BPoly.from_derivatives, same septics", scipy_rate, "segments/s"),
        ("ratio ours / scipy", case1 / scipy_rate, "x"),
        ("stream with every 2nd waypoint singular (Case II)", mixed, "segments/s"),
        ("stream with 2 of 3 waypoints singular (Case III)", double, "segments/s"),
    ])
    assert n1 == N and n2 == N and n3 == N
