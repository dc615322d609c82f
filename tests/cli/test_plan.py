"""``servo-rt plan`` and ``servo-rt plot`` from the command line."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_rt.cli.main import main
from servo_rt.core import FeedForward
from servo_rt.planner import plan_pvt, plan_septic
from servo_rt.planner.csvio import read_trajectory, read_waypoints

NINE = Path("examples/paper-nine-points.csv")


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_plan_writes_the_sampled_trajectory(tmp_path: Path, capsys) -> None:
    out = tmp_path / "s.csv"
    rc, _, err = run(["plan", str(NINE), "--out", str(out), "--dt", "0.001"], capsys)
    assert rc == 0 and "4001 samples" in err
    header, rows = read_trajectory(out)
    assert header == ["t", "q", "v", "a", "j", "s"]
    assert np.allclose(rows[:, 0], np.arange(4001) * 0.001, atol=1e-12)
    ref = plan_septic(read_waypoints(NINE)[""]).evaluate(rows[:, 0])
    assert np.allclose(rows[:, 1:], ref, rtol=1e-12, atol=1e-12)


def test_plan_includes_an_off_grid_end_and_later_segment_at_knots(tmp_path: Path, capsys) -> None:
    wp = tmp_path / "w.csv"
    wp.write_text("q,v,a,j,T\n0,0,0,0,0.3\n1,1,0,0,0.25\n2,0,0,0,\n")
    out = tmp_path / "o.csv"
    assert run(["plan", str(wp), "--out", str(out), "--dt", "0.1"], capsys)[0] == 0
    _, rows = read_trajectory(out)
    assert rows[-1, 0] == pytest.approx(0.55) and rows[-2, 0] == pytest.approx(0.5)
    knot = rows[np.isclose(rows[:, 0], 0.3)][0]
    later = plan_septic(read_waypoints(wp)[""])
    assert knot[1:] == pytest.approx(later.evaluate(np.array([later.t0[1]]))[0], rel=1e-9, abs=1e-9)


def test_plan_pvt_and_feedforward_column(tmp_path: Path, capsys) -> None:
    out = tmp_path / "p.csv"
    ff = "J1=0.01,J2=0.02,b1=0.001,b2=0.003,k=30"
    rc, _, _ = run(["plan", str(NINE), "--method", "pvt", "--ff", ff, "--out", str(out)], capsys)
    assert rc == 0
    header, rows = read_trajectory(out)
    assert header[-1] == "tau_ff"
    ref = plan_pvt(read_waypoints(NINE)[""]).evaluate(rows[:, 0])
    assert np.allclose(rows[:, 1:6], ref, rtol=1e-12, atol=1e-12)
    model = FeedForward.from_physical(0.01, 0.02, 0.001, 0.003, 30)
    assert np.allclose(rows[:, -1], model.torque(rows[:, 1:6]), rtol=1e-12, atol=1e-15)


def test_multi_joint_file(tmp_path: Path, capsys) -> None:
    wp = tmp_path / "m.csv"
    wp.write_text("T,base.q,base.v,base.a,base.j,elbow.q,elbow.v,elbow.a,elbow.j\n"
                  "0.5,0,0,0,0,1,0,0,0\n0.5,0.5,,,,1.5,0.2,0,0\n,1,0,0,0,0,0,0,0\n")
    out = tmp_path / "o.csv"
    assert run(["plan", str(wp), "--out", str(out)], capsys)[0] == 0
    header, rows = read_trajectory(out)
    assert header[:7] == ["t", "base.q", "base.v", "base.a", "base.j", "base.s", "elbow.q"]
    assert rows[-1, header.index("elbow.q")] == pytest.approx(0.0, abs=1e-12)
    assert rows[-1, header.index("base.q")] == pytest.approx(1.0)


BAD = [
    ("q,v,a,T\n0,0,0,1\n1,0,0,\n", "missing column 'j'"),
    ("q,v,a,j,T\n0,0,0,0,1\n1,x,0,0,\n", "row 2, column v: not a number: 'x'"),
    ("q,v,a,j,T\n0,0,0,0,1\n1,nan,0,0,\n", "row 2, column v: must be finite"),
    ("q,v,a,j,T\n0,0,0,0,1\n1,0,inf,0,\n", "row 2, column a: must be finite"),
    ("q,v,a,j,T\n0,0,0,0,0\n1,0,0,0,\n", "row 1, column T: duration must be > 0"),
    ("q,v,a,j,T\n0,,0,0,1\n1,0,0,0,\n", "row 1, column v: the first waypoint"),
    ("q,v,a,j,T\n0,0,0,0,1\n", "at least two waypoints"),
    ("q,v,a,j,T,w\n0,0,0,0,1,3\n1,0,0,0,,3\n", "unknown column 'w'"),
    ("q,v,a,j,T\n0,0,0,0,1\n,0,0,0,\n", "row 2, column q: position is required"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_input_exit_2_one_line_nothing_written(tmp_path: Path, capsys, text: str,
                                                   message: str) -> None:
    wp = tmp_path / "bad.csv"
    wp.write_text(text)
    out = tmp_path / "out.csv"
    rc, _, err = run(["plan", str(wp), "--out", str(out)], capsys)
    assert rc == 2
    assert message in err and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.iterdir()) == [wp]


@pytest.mark.parametrize(("ff", "message"), [
    ("J1=1,J2=1,b1=0,b2=0", "missing parameter k"),
    ("J1=1,J2=1,b1=0,b2=0,k=0", "parameter k: must be > 0"),
    ("J1=1,J2=1,b1=0,b2=-1,k=3", "parameter b2: must be >= 0"),
    ("J1=1,J2=abc,b1=0,b2=0,k=3", "parameter J2: not a number"),
    ("J1=1,J2=1,b1=0,b2=0,k=3,m=2", "unknown parameter 'm'"),
])
def test_bad_ff_parameters(tmp_path: Path, capsys, ff: str, message: str) -> None:
    out = tmp_path / "out.csv"
    rc, _, err = run(["plan", str(NINE), "--ff", ff, "--out", str(out)], capsys)
    assert rc == 2 and message in err and not out.exists()


def test_console_script_and_plot(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    exe = Path(sys.executable).with_name("servo-rt")
    s, p = tmp_path / "septic.csv", tmp_path / "pvt.csv"
    for method, out in (("septic", s), ("pvt", p)):
        subprocess.run([str(exe), "plan", str(NINE), "--method", method, "--out", str(out)],
                       check=True, capture_output=True)
    png = tmp_path / "fig5.png"
    subprocess.run([str(exe), "plot", str(s), str(p), "--out", str(png)], check=True,
                   capture_output=True)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    bad = subprocess.run([str(exe), "plan", str(tmp_path / "missing.csv")], capture_output=True,
                         text=True, check=False)
    assert bad.returncode == 2 and "cannot read" in bad.stderr
