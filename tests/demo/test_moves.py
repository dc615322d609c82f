"""The demo's moves: the brief's control requests, and tables equal to the paper's."""
from __future__ import annotations

import numpy as np
import pytest

from servo_rt.demo.moves import SEPTIC_BACK, SESSION, TRAPEZOID
from servo_rt.paper.fig9 import septic_table, trapezoid_table


def test_requests_are_the_papers_moves() -> None:
    assert TRAPEZOID.request(0.0) == {"cmd": "move", "profile": "trapezoid", "accel": 20000.0,
                                      "waypoints": [{"q": 162.0, "T": 0.82}],
                                      "feedforward": False}
    assert SEPTIC_BACK.request(162.0) == {"cmd": "move", "waypoints": [{"q": 0.0, "T": 0.82}]}
    assert sum(m.distance for m in SESSION) == 0.0


def test_trapezoid_table_is_the_papers() -> None:
    ours, paper = TRAPEZOID.table(0.0, 0.0), trapezoid_table()
    t = np.arange(1640) * 0.0005 + 0.00025        # between the knots (0.01 s, 0.81 s)
    assert np.allclose(ours.evaluate(t, order=2), paper.evaluate(t, order=2), rtol=1e-9,
                       atol=1e-6)
    assert ours.t_end == pytest.approx(0.82, abs=1e-12)
    assert ours.end_state()[0] == pytest.approx(162.0, abs=1e-9)


def test_septic_back_is_the_papers_septic_mirrored() -> None:
    t = np.linspace(0.0, 0.82, 1641)
    back = SEPTIC_BACK.table(162.0, 1.5).evaluate(t + 1.5)
    out = septic_table().evaluate(t)
    assert np.allclose(back[:, 0], 162.0 - out[:, 0], atol=1e-9)
    assert np.allclose(back[:, 1:], -out[:, 1:], rtol=1e-9, atol=1e-6)
    assert back[-1, 0] == pytest.approx(0.0, abs=1e-9)
