"""cyclictest helper: percentile arithmetic against hand counts, and one short real run."""

from __future__ import annotations

import json
import os
import shutil

import pytest
from cyclictest import CyclictestError, parse_json, percentile, run_cyclictest

# Trimmed from a real `cyclictest -m -p 80 -i 500 -l 10 -q -h 100 --json=...` document (2.40),
# with one sample (1364 us) above the 100-us histogram range.
DOC = {
    "rt_test_version:": "2.40",
    "thread": {"0": {"histogram": {"10": 1, "14": 3, "15": 4, "40": 1},
                     "cycles": 10, "min": 10, "max": 1364, "avg": 150.1}},
}


def test_percentile_nearest_rank() -> None:
    hist = {10: 1, 14: 3, 15: 4, 40: 1}  # sorted samples: 10 14 14 14 15 15 15 15 40 | 1364
    assert percentile(hist, 10, 10, 1364) == 10  # rank 1
    assert percentile(hist, 10, 50, 1364) == 15  # rank 5
    assert percentile(hist, 10, 90, 1364) == 40  # rank 9
    assert percentile(hist, 10, 99, 1364) == 1364  # rank 10: the overflow, taken at max


def test_parse_json_counts_overflows() -> None:
    s = parse_json(json.loads(json.dumps(DOC)))
    assert s["cycles"] == 10 and s["overflows"] == 1
    assert (s["min_us"], s["p50_us"], s["max_us"]) == (10.0, 15.0, 1364.0)
    assert s["p999_us"] == 1364.0


def test_parse_json_rejects_other_documents() -> None:
    with pytest.raises(CyclictestError, match="thread 0"):
        parse_json({"thread": {}})


@pytest.mark.skipif(shutil.which("cyclictest") is None, reason="cyclictest not installed (rt-tests)")
def test_short_real_run() -> None:
    prio = 80 if os.geteuid() == 0 else None
    r = run_cyclictest(interval_us=500, loops=400, priority=prio, mlock=prio is not None)
    assert r.cycles == 400
    assert 0 <= r.min_us <= r.p50_us <= r.p99_us <= r.p999_us <= r.max_us
