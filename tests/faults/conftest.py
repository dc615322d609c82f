"""Make hil/ (a folder of scripts, not a package) importable for the bus fault scenarios (hil/netns.py)."""

from __future__ import annotations

import sys
from pathlib import Path

HIL_DIR = Path(__file__).resolve().parents[2] / "hil"
if str(HIL_DIR) not in sys.path:
    sys.path.insert(0, str(HIL_DIR))

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

OUT = Path(__file__).resolve().parents[2] / "out" / "faults"


@dataclass
class FaultTable:
    """The rows of docs/faults.md, one per fault kind, as the scenarios measured them."""

    rows: list[dict[str, Any]] = field(default_factory=list)

    def add(self, kind: str, *, injected: int, detected: int, ticks: list[int],
            torque_zero: str, recovered: str, lost: str) -> None:
        t = np.asarray(ticks, dtype=float)
        self.rows.append({"kind": kind, "injected": injected, "detected": detected,
                          "ticks_p50": float(np.median(t)) if len(t) else None,
                          "ticks_max": int(t.max()) if len(t) else None,
                          "torque_zero": torque_zero, "recovered": recovered, "lost": lost})

    def markdown(self) -> str:
        head = ("| fault | injected | detected | ticks to detection p50 / max | torque zero "
                "from | recovered | lost |\n|---|---|---|---|---|---|---|")
        lines = [head]
        for r in self.rows:
            ticks = "-" if r["ticks_p50"] is None else f"{r['ticks_p50']:g} / {r['ticks_max']}"
            lines.append(f"| {r['kind']} | {r['injected']} | {r['detected']} | {ticks} | "
                         f"{r['torque_zero']} | {r['recovered']} | {r['lost']} |")
        return "\n".join(lines) + "\n"


@pytest.fixture(scope="session")
def fault_table() -> Iterator[FaultTable]:
    """Collects the scenarios' rows; prints the table and writes out/faults/table.md at the
    end of the session (docs/faults.md is filled from it)."""
    table = FaultTable()
    yield table
    if table.rows:
        OUT.mkdir(parents=True, exist_ok=True)
        text = table.markdown()
        (OUT / "table.md").write_text(text)
        (OUT / "table.json").write_text(json.dumps(table.rows, indent=1))
        print("\n" + text)
