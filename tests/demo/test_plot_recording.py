"""``servo-rt plot RUN.npz``: daemon recordings beside trajectory CSVs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from servo_rt.cli.main import main
from servo_rt.daemon.recorder import DTYPE

pytest.importorskip("matplotlib")


def fake_recording(path: Path, n: int = 2000) -> Path:
    t = np.arange(n) * 0.0005
    cols = {name: np.zeros(n, dtype=DTYPE[name]) for name in DTYPE.names}
    cols["k"] = np.arange(n)
    cols["t"] = t
    cols["q_ref"] = np.sin(t)
    cols["q"] = np.sin(t - 0.001)
    cols["error"] = cols["q_ref"] - cols["q"]
    cols["tau"] = 0.1 * np.cos(t)
    cols["link_acc"] = np.sin(40 * t)
    np.savez(path, **cols)
    return path


def is_png(p: Path) -> bool:
    return p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_plot_npz_and_csv_recordings(tmp_path: Path, capsys) -> None:
    run = fake_recording(tmp_path / "run.npz")
    assert main(["plot", str(run)]) == 0
    assert is_png(tmp_path / "run.png")
    # the recorder's CSV form
    from servo_rt.daemon.recorder import load

    d = load(run)
    csv = tmp_path / "run2.csv"
    np.savetxt(csv, np.column_stack([d[n].astype(float) for n in DTYPE.names]), delimiter=",",
               header=",".join(DTYPE.names), comments="")
    out = tmp_path / "both.png"
    assert main(["plot", str(run), str(csv), "--label", "a", "--label", "b", "--out",
                 str(out)]) == 0
    assert is_png(out)


def test_plot_errors_name_the_file(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=np.zeros(3))
    assert main(["plot", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "bad.npz" in err and "not a daemon recording" in err
    traj = tmp_path / "traj.csv"
    traj.write_text("t,q\n0,0\n1,1\n")
    run = fake_recording(tmp_path / "run.npz")
    assert main(["plot", str(run), str(traj), "--out", str(tmp_path / "y.png")]) == 2
    assert "traj.csv" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "y.png").exists()


def test_recorder_keeps_latency_and_the_plot_draws_its_histogram(tmp_path: Path) -> None:
    """The recording carries each tick's wake-up latency; the plot gains a histogram panel."""
    from servo_rt.daemon.recorder import Recorder, load
    from servo_rt.daemon.servo import sample_dtype
    from servo_rt.daemon.state import State
    from servo_rt.plotting import load_recording, plot_recordings

    rec = Recorder(tmp_path / "r.npz")
    lat = np.random.default_rng(1).lognormal(3.0, 0.6, 3000)  # us
    s = np.zeros(len(lat), sample_dtype())      # the servo thread's telemetry samples
    s["index"] = np.arange(len(lat))
    s["ref_q"] = s["q_cmp"] = s["meas"] = 1.0
    s["fresh"] = 1
    s["latency_ns"] = (lat * 1e3).astype(np.int64)
    for part in np.array_split(np.arange(len(lat)), 7):    # as the mainline thread reads them
        rec.push_samples(s[part], s["index"][part] * 0.0005, State.ENABLED)
    d = load(rec.save())
    assert np.array_equal(d["k"], np.arange(len(lat))) and np.all(d["fresh"] == 1)
    assert np.allclose(d["latency_us"], np.floor(lat * 1e3) * 1e-3, rtol=1e-6)
    joint = load_recording(tmp_path / "r.npz")["joint1"]
    plain = plot_recordings([("a", {k: v for k, v in joint.items() if k != "latency_us"})],
                            tmp_path / "plain.png")
    withhist = plot_recordings([("a", joint)], tmp_path / "h.png")
    from PIL import Image  # matplotlib depends on pillow

    assert Image.open(withhist).size[1] > Image.open(plain).size[1]  # one panel more


def robot_recording(path: Path, joints: tuple[str, ...], n: int = 800) -> Path:
    """A recording of several joints as the daemon writes it (Recorder, every axis's samples
    interleaved per tick as the servo thread publishes them)."""
    from servo_rt.daemon.recorder import Recorder
    from servo_rt.daemon.servo import sample_dtype
    from servo_rt.daemon.state import State

    rec = Recorder(path, joints=joints)
    s = np.zeros(n * len(joints), sample_dtype())
    s["index"] = np.repeat(np.arange(n), len(joints))
    s["axis"] = np.tile(np.arange(len(joints)), n)
    t = s["index"] * 0.001
    s["ref_q"] = np.sin(t) * (s["axis"] + 1)
    s["meas"] = s["ref_q"] - 0.01
    s["link_acc"] = np.sin(30 * t)
    rec.push_samples(s, t, State.MOVING)
    return rec.save()


def test_a_robot_recording_draws_a_column_per_joint(tmp_path: Path, capsys) -> None:
    from PIL import Image

    run = robot_recording(tmp_path / "robot.npz", ("j1", "j2", "j3"))
    assert main(["plot", str(run), "--out", str(tmp_path / "all.png")]) == 0
    assert main(["plot", str(run), "--joints", "j3", "--out", str(tmp_path / "j3.png")]) == 0
    assert main(["plot", str(run), "--joints", "j1,j2", "--out", str(tmp_path / "two.png")]) == 0
    w = {k: Image.open(tmp_path / f"{k}.png").size[0] for k in ("all", "j3", "two")}
    assert w["j3"] < w["two"] < w["all"]            # one column of panels per joint
    assert main(["plot", str(run), "--joints", "j4", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "--joints" in err and "'j4'" in err and "j1, j2, j3" in err
    assert not (tmp_path / "x.png").exists()
