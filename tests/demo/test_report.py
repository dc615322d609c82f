"""The table and the JSON clean-up."""
from __future__ import annotations

import json
import math

import numpy as np

from servo_rt.demo.report import ROWS, table_lines
from servo_rt.jsonreport import clean


def test_table_has_every_row_and_column() -> None:
    m = {key: 1.5 for key, _, _ in ROWS}
    res = {"a": {"can": m, "offline": m}, "b": {"can": m, "offline": {}}}
    lines = table_lines(res, {"a": "trapezoid + PID", "b": "septic + FF + PID"})
    assert "trapezoid + PID" in lines[0] and "septic + FF + PID" in lines[0]
    assert lines[1].split() == ["unit", "CAN", "offline", "CAN", "offline"]
    assert len(lines) == 2 + len(ROWS)
    assert all(line.count("1.5") == 3 for line in lines[2:])


def test_clean_makes_json() -> None:
    data = {"x": np.float64(1.5), "n": np.int64(3), "bad": math.inf, "l": [np.float32(2)]}
    assert json.loads(json.dumps(clean(data))) == {"x": 1.5, "n": 3, "bad": None, "l": [2.0]}


def test_fault_text_names_emcy_codes() -> None:
    from servo_rt.demo.session import explain_fault

    assert explain_fault("emcy", "EMCY 0x8700 from node 1") == \
        "emcy: EMCY 0x8700 (sync loss) from node 1"
    assert explain_fault("following-error", "|6.4| rad > 3 rad") == \
        "following-error: |6.4| rad > 3 rad"
