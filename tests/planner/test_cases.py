"""Each planner case against the boundary-condition linear system solved numerically.

The reference systems are written in local physical time tau = t - t0 (power basis
in seconds), not the planner's normalised time, and solved with numpy; Case I is
also checked against scipy's BPoly.from_derivatives.
"""
from __future__ import annotations

from math import factorial

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.interpolate import BPoly

from servo_rt.planner import OnlinePlanner, SegmentTable, Waypoint, hermite, plan_septic, septic

from .strategies import durations, finite, regular, singular


def deriv_row(tau: float, degree: int, n: int) -> np.ndarray:
    """Row of d^n/dtau^n [tau^0 .. tau^degree] at tau."""
    row = np.zeros(degree + 1)
    for k in range(n, degree + 1):
        row[k] = factorial(k) / factorial(k - n) * tau ** (k - n)
    return row


def local_eval(b: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """q, v, a, j of the local power series b at tau."""
    return np.array([[deriv_row(t, len(b) - 1, n) @ b for n in range(4)] for t in tau])


def table_at(table: SegmentTable, i: int, tau: np.ndarray) -> np.ndarray:
    t = table.t0[i] + tau
    return table.evaluate(np.minimum(t, table.t0[i] + table.T[i] * (1 - 1e-15)))[:, :4]


class TwoSegmentSystem:
    """Boundary conditions on two polynomials in local time: unknowns are their coefficients
    (n1 of the first, n2 of the second); each equation is a row on either or both."""

    def __init__(self, n1: int, n2: int) -> None:
        self.n1, self.n2 = n1, n2
        self.rows: list[np.ndarray] = []
        self.rhs: list[float] = []

    def eq(self, r1: np.ndarray | None, r2: np.ndarray | None, value: float) -> None:
        row = np.zeros(self.n1 + self.n2)
        if r1 is not None:
            row[: self.n1] = r1
        if r2 is not None:
            row[self.n1:] = r2
        self.rows.append(row)
        self.rhs.append(value)

    def solve(self, n: int) -> np.ndarray:
        A = np.array(self.rows)
        assert A.shape == (n, n)
        return np.linalg.solve(A, np.array(self.rhs))


def assert_close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-8) -> None:
    scale = np.maximum(np.abs(b).max(axis=0), 1.0)
    assert np.all(np.abs(a - b) <= rtol * scale), np.abs(a - b).max(axis=0) / scale


@given(regular(), regular(T=False))
def test_case1_against_linear_system_and_bpoly(p1: Waypoint, p2: Waypoint) -> None:
    table = plan_septic([p1, p2])
    assert len(table) == 1 and table.degree[0] == 7
    T = p1.T
    A, rhs = [], []
    for n, (x0, x1) in enumerate(zip(p1.state(), p2.state(), strict=True)):
        A += [deriv_row(0.0, 7, n), deriv_row(T, 7, n)]
        rhs += [x0, x1]
    b = np.linalg.solve(np.array(A), np.array(rhs))
    tau = np.linspace(0, T, 9)
    got = table_at(table, 0, tau)
    assert_close(got, local_eval(b, tau))
    bp = BPoly.from_derivatives([0.0, T], [list(p1.state()), list(p2.state())])
    ref = np.column_stack([bp(tau, nu=n) for n in range(4)])
    assert_close(got, ref)


@given(regular(), singular(), regular(T=False))
def test_case2_against_13_equations(p1: Waypoint, p2: Waypoint, p3: Waypoint) -> None:
    table = plan_septic([p1, p2, p3])
    assert list(table.degree) == [6, 5]
    T1, T2 = p1.T, p2.T
    n1, n2 = 7, 6  # sextic, quintic coefficients
    system = TwoSegmentSystem(n1, n2)
    eq = system.eq

    for n, x in enumerate(p1.state()):
        eq(deriv_row(0, 6, n), None, x)
    eq(deriv_row(T1, 6, 0), None, p2.q)
    eq(None, deriv_row(0, 5, 0), p2.q)
    for n, x in enumerate(p3.state()):
        eq(None, deriv_row(T2, 5, n), x)
    for n in (1, 2, 3):
        eq(deriv_row(T1, 6, n), -deriv_row(0, 5, n), 0.0)
    sol = system.solve(13)
    assert_close(table_at(table, 0, np.linspace(0, T1, 7)), local_eval(sol[:n1], np.linspace(0, T1, 7)))
    assert_close(table_at(table, 1, np.linspace(0, T2, 7)), local_eval(sol[n1:], np.linspace(0, T2, 7)))


@given(regular(), singular(), singular(), regular(T=False))
def test_case3_against_10_equations(p1: Waypoint, p2: Waypoint, p3: Waypoint,
                                    p4: Waypoint) -> None:
    table = plan_septic([p1, p2, p3, p4])
    assert list(table.degree[:2]) == [5, 3]
    T1, T2 = p1.T, p2.T
    n1, n2 = 6, 4
    system = TwoSegmentSystem(n1, n2)
    eq = system.eq

    for n, x in enumerate(p1.state()):
        eq(deriv_row(0, 5, n), None, x)
    eq(deriv_row(T1, 5, 0), None, p2.q)
    eq(None, deriv_row(0, 3, 0), p2.q)
    eq(None, deriv_row(T2, 3, 0), p3.q)
    for n in (1, 2, 3):
        eq(deriv_row(T1, 5, n), -deriv_row(0, 3, n), 0.0)
    sol = system.solve(10)
    assert_close(table_at(table, 0, np.linspace(0, T1, 7)), local_eval(sol[:n1], np.linspace(0, T1, 7)))
    assert_close(table_at(table, 1, np.linspace(0, T2, 7)), local_eval(sol[n1:], np.linspace(0, T2, 7)))
    # the state the cubic reaches at P3 starts the next group (a septic to P4)
    end_of_cubic = local_eval(sol[n1:], np.array([T2]))[0]
    start_next = table.evaluate(np.array([table.t0[2]]))[0, :4]
    assert_close(start_next[None, :], end_of_cubic[None, :], 1e-9)


def test_singular_last_waypoint_is_at_rest() -> None:
    table = plan_septic([Waypoint(0, 1, 0, 0, 1.0), Waypoint(2.0, None, None, None, 1.0),
                         Waypoint(3.0, 5.0, None, None)])
    end = table.end_state()
    assert end[0] == pytest.approx(3.0)
    assert np.allclose(end[1:4], 0.0, atol=1e-12)


def test_partly_known_waypoint_is_singular() -> None:
    """v given but a unknown: all three are unknown (v is ignored)."""
    a = plan_septic([Waypoint(0, 0, 0, 0, 1.0), Waypoint(1.0, 7.0, None, 0.0, 1.0),
                     Waypoint(2.0, 0, 0, 0)])
    b = plan_septic([Waypoint(0, 0, 0, 0, 1.0), Waypoint(1.0, None, None, None, 1.0),
                     Waypoint(2.0, 0, 0, 0)])
    assert np.array_equal(a.data, b.data)


@given(st.lists(finite, min_size=8, max_size=8), durations)
def test_hermite_order5_matches_bpoly(vals: list[float], T: float) -> None:
    """The snap-continuous (9th-degree) Hermite building block against scipy."""
    start, end = np.array(vals[:4] + [0.5]), np.array(vals[4:] + [-0.25])
    c = hermite(T, start, end)
    bp = BPoly.from_derivatives([0.0, T], [list(start), list(end)])
    x = np.linspace(0, 1, 11)
    for n in range(5):
        ours = np.polynomial.polynomial.polyval(x, np.polynomial.polynomial.polyder(c, n)) / T**n
        ref = bp(x * T, nu=n)
        assert np.allclose(ours, ref, rtol=1e-7, atol=1e-7 * max(1.0, np.abs(ref).max()))
    assert np.allclose(hermite(T, start[:4], end[:4]), septic(T, *start[:4], *end[:4]),
                       rtol=1e-9, atol=1e-9)


def test_online_emits_as_soon_as_lookahead_allows() -> None:
    p = OnlinePlanner(Waypoint(0, 0, 0, 0, 0.5))
    assert len(p.push(Waypoint(1, 0.5, 0, 0, 0.5))) == 1  # Case I on P2
    assert len(p.push(Waypoint(2, None, None, None, 0.5))) == 0  # singular: wait
    assert list(p.push(Waypoint(3, 0, 0, 0, 0.5)).degree) == [6, 5]  # Case II on P3
    assert len(p.push(Waypoint(4, None, None, None, 0.5))) == 0
    assert len(p.push(Waypoint(5, None, None, None, 0.5))) == 0  # P3 singular, may be last
    assert list(p.push(Waypoint(6, 0, 0, 0, 0.7)).degree) == [5, 3, 7]  # Case III, then Case I
    assert p.pending == 0
    assert len(p.push(Waypoint(7, None, None, None, 0.5))) == 0
    out = p.finish()  # the singular last waypoint is at rest: Case I
    assert list(out.degree) == [7]
    assert out.end_state()[1] == 0.0
