"""Benchmarks: each prints its figure beside the baseline measured in the same run.

Run: .venv/bin/python -m pytest bench -s --benchmark-enable
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest


@pytest.fixture
def report():
    """Print a table and append it to bench/results/<name>.json (if BENCH_RESULTS is set)."""
    def _report(name: str, rows: list[tuple[str, float, str]], notes: str = "") -> None:
        width = max(len(r[0]) for r in rows)
        print(f"\n== {name} ==")
        for label, value, unit in rows:
            print(f"  {label:<{width}}  {value:>12.4g} {unit}")
        if notes:
            print(f"  {notes}")
        out = os.environ.get("BENCH_RESULTS")
        if out:
            Path(out).mkdir(parents=True, exist_ok=True)
            # a name's "/" (e.g. "frames/cycle") is not a folder
            Path(out, f"{name.replace('/', '-')}.json").write_text(json.dumps(
                {"rows": [{"label": r[0], "value": r[1], "unit": r[2]} for r in rows],
                 "notes": notes}, indent=2))
    return _report
