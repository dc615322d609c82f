"""A ring of per-tick telemetry: written by the loop thread, read by the control server.

One writer (the loop), any number of readers, no locks: each field is a numpy array written at
``head % capacity`` before ``head`` advances; a reader keeps its own cursor and learns how many
samples the writer overwrote before it could read them (``dropped``).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

FIELDS = ("k", "t", "q_ref", "q", "error", "tau", "status")
UNITS = {"k": "tick", "t": "s", "q_ref": "rad", "q": "rad", "error": "rad", "tau": "N*m",
         "status": "SRT_* code"}


class TelemetryRing:
    """``capacity`` samples of :data:`FIELDS` (``axis`` sides as configured)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = int(capacity)
        self.k = np.zeros(capacity, dtype=np.int64)
        self.t = np.zeros(capacity)
        self.q_ref = np.zeros(capacity)
        self.q = np.zeros(capacity)
        self.error = np.zeros(capacity)
        self.tau = np.zeros(capacity)
        self.status = np.zeros(capacity, dtype=np.int32)
        self.head = 0  # samples written so far

    def push(self, k: int, t: float, q_ref: float, q: float, error: float, tau: float,
             status: int) -> None:
        i = self.head % self.capacity
        self.k[i] = k
        self.t[i] = t
        self.q_ref[i] = q_ref
        self.q[i] = q
        self.error[i] = error
        self.tau[i] = tau
        self.status[i] = status
        self.head += 1  # published last

    def read(self, cursor: int, max_samples: int = 1000, decimation: int = 1,
             fields: Sequence[str] = FIELDS) -> tuple[int, list[dict[str, float | int]], int]:
        """Samples after ``cursor`` with ``k % decimation == 0``:
        (new cursor, samples, samples lost because the writer lapped the reader)."""
        head = self.head
        dropped = 0
        oldest = head - self.capacity
        if cursor < oldest:
            dropped = oldest - cursor
            cursor = oldest
        end = min(head, cursor + max_samples * decimation)
        got: list[tuple[int, dict[str, float | int]]] = []
        cols = [(f, getattr(self, f)) for f in fields]
        for n in range(cursor, end):
            i = n % self.capacity
            if int(self.k[i]) % decimation:
                continue
            got.append((n, {f: col[i].item() for f, col in cols}))
        valid_from = self.head - self.capacity  # the writer may have lapped us while we read
        if valid_from > cursor:
            dropped += valid_from - cursor
            got = [(n, smp) for n, smp in got if n >= valid_from]
        return end, [smp for _, smp in got], dropped
