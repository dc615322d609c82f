"""Bad input to every subcommand: one line on stderr naming the culprit, exit status 2, no
traceback, nothing written or created (docs/configuration.md, "Errors").

The table runs the CLI in-process (servo_rt.cli.main.main) against files made in a temporary
folder; no bus, daemon, namespace or socket is opened (the checks come first, and the bus
openers are replaced by a failing stub to make sure of it).
"""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from servo_rt.cli.main import EXIT_BROKEN_PIPE, main
from servo_rt.daemon.config import example_config_path

DATA = example_config_path().parent
NINE = DATA / "paper-nine-points.csv"
AXIS = (DATA / "axis-sim.toml").read_text()
PLANT = (DATA / "plant-sim.toml").read_text()
BINARY = bytes(range(256)) * 4
NOWHERE = Path("/nonexistent")


def make_files(d: Path) -> None:
    """The inputs the table refers to as {d}/NAME."""
    (d / "wp.csv").write_text(NINE.read_text())
    (d / "bin.csv").write_bytes(BINARY)
    (d / "bin.toml").write_bytes(BINARY)
    (d / "bin.npz").write_bytes(BINARY)
    (d / "nul.csv").write_bytes(b"q,v,a,j,T\n0,0,0,0,1\x00\x00\n")
    (d / "bad.toml").write_text("[loop\nperiod_s = 1\n")
    (d / "kpp.toml").write_text(AXIS.replace("\nkp = ", "\nkpp = "))
    second = AXIS[AXIS.index("[[axes]]"):].replace('name = "joint1"', 'name = "joint2"') \
        .replace("node_id = 1", "node_id = 2")
    # two axes fit one bus at 1 kHz, not at 2 kHz; a bus name that is not there
    (d / "two_axes.toml").write_text((AXIS + second.replace('name = "joint2"',
                                                            'name = "joint2"\nbus = "bus1"'))
                                     .replace("period_s = 0.0005 ", "period_s = 0.001  "))
    (d / "bus_full.toml").write_text(AXIS + second)
    (d / "record_cfg.toml").write_text(AXIS.replace('file = ""', 'file = "/nonexistent/r.npz"'))
    (d / "plant_typo.toml").write_text(PLANT + "J_link = 0.1\n")
    (d / "drive_typo.toml").write_text("[drive]\nencoder_count = 4096\n")
    (d / "sim_typo.toml").write_text('[plant]\nmodel = "hd_arm"\n[pid]\nkpp = 1.0\n')
    (d / "sim_table.toml").write_text('[plant]\nmodel = "hd_arm"\n[pidd]\nkp = 1.0\n')
    (d / "traj.csv").write_text("t,q,v,a,j,s\n0,0,0,0,0,0\n0.1,x,0,0,0,0\n")
    (d / "moves.json").write_text("[1, 2")
    (d / "adir").mkdir()


# (argv with {d} = the folder of make_files, a string that the error line must contain)
CASES: list[tuple[str, str]] = [
    # plan
    ("plan {d}/missing.csv", "missing.csv"),
    ("plan {d}/bin.csv", "bin.csv: not UTF-8"),
    ("plan {d}/nul.csv", "nul.csv: a binary file"),
    ("plan {d}/adir", "adir: is a folder"),
    ("plan {d}/wp.csv --dt 0", "--dt"),
    ("plan {d}/wp.csv --dt -1", "--dt"),
    ("plan {d}/wp.csv --dt nan", "--dt"),
    ("plan {d}/wp.csv --dt abc", "--dt"),
    ("plan {d}/wp.csv --dt 1e-12", "--dt 1e-12: would need"),
    ("plan {d}/wp.csv --out /nonexistent/x.csv", "--out /nonexistent/x.csv"),
    ("plan {d}/wp.csv --out {d}/nofolder/x.csv", "--out"),
    ("plan {d}/wp.csv --out {d}/x.txt", "--out"),
    ("plan {d}/wp.csv --out {d}/adir", "--out {d}/adir: is a folder"),
    ("plan {d}/wp.csv --segments {d}/no/seg.csv", "--segments"),
    ("plan {d}/wp.csv --plot {d}/x.jpgg", "--plot"),
    ("plan {d}/wp.csv --ff J1=1", "--ff"),
    ("plan {d}/wp.csv --method foo", "--method"),
    # plot
    ("plot {d}/missing.csv", "missing.csv"),
    ("plot {d}/bin.csv --out {d}/o.png", "bin.csv"),
    ("plot {d}/traj.csv --out {d}/o.png", "traj.csv row 2, column q"),
    ("plot {d}/bin.npz", "bin.npz"),
    ("plot {d}/wp.csv --out /nonexistent/o.png", "--out"),
    ("plot {d}/wp.csv --out {d}/o.txt", "--out"),
    ("plot {d}/traj.csv --label a --label b", "--label"),
    # paper
    ("paper fig9 --out /nonexistent/sub", "--out"),
    ("paper fig9 --out {d}/wp.csv", "--out"),
    ("paper fig10 --out {d}/p", "fig10"),
    ("paper fig9", "--out"),
    ("paper fig9 --out {d}/p --delay 2", "--delay"),
    # sim
    ("sim --duration 1e9", "--duration: would need"),
    ("sim --duration -1", "--duration"),
    ("sim --duration 0", "--duration"),
    ("sim --time 0", "--time"),
    ("sim --time 1e9", "--time: would need"),
    ("sim --distance nan", "--distance"),
    ("sim --out /nonexistent/x.npz", "--out /nonexistent/x.npz"),
    ("sim --out {d}/x.txt", "--out"),
    ("sim --config {d}/bin.toml", "bin.toml"),
    ("sim --config {d}/bad.toml", "bad.toml: invalid TOML"),
    ("sim --config {d}/missing.toml", "missing.toml"),
    ("sim --config {d}/sim_typo.toml", "pid.kpp: unknown key; did you mean 'kp'?"),
    ("sim --config {d}/sim_table.toml", "pidd: unknown key; did you mean 'pid'?"),
    ("sim --config {d}/sim_typo.toml --plant spong", "--plant"),
    # plant (the simulated drive): all before its bus is opened
    ("plant --node-id 0", "--node-id"),
    ("plant --node-id 128", "--node-id"),
    ("plant --config {d}/drive_typo.toml", "drive_typo.toml: drive.encoder_count: unknown key"),
    ("plant --config {d}/plant_typo.toml", "plant_typo.toml: plant.params.J_link: unknown key"),
    ("plant --config {d}/bin.toml", "bin.toml"),
    ("plant --log /nonexistent/d.csv", "--log"),
    ("plant --log {d}/d.txt", "--log"),
    ("plant --rt-priority 100", "--rt-priority"),
    ("plant --bitrate 5", "--bitrate"),
    ("plant --interface sockettcan", "--interface"),
    # run (the daemon): all before its bus is opened
    ("run --record {d}/x.txt", "--record"),
    ("run --record /nonexistent/x.npz", "--record"),
    ("run --boot-timeout -1", "--boot-timeout"),
    ("run --boot-timeout 0", "--boot-timeout"),
    ("run --config {d}/kpp.toml", "axes[0].pid.kpp: unknown key; did you mean 'kp'?"),
    ("run --config {d}/bin.toml", "bin.toml"),
    ("run --config {d}/missing.toml", "missing.toml"),
    ("run --config {d}/two_axes.toml", ("axes[1].bus: no bus named 'bus1'; did you mean "
                                        "'bus0'?")),
    ("run --config {d}/bus_full.toml", ("2 buses at 1000000 bit/s would fit: bus 1: joint1; "
                                        "bus 2: joint2; or keep this assignment with a period "
                                        "of at least 850 us")),
    ("run --config {d}/record_cfg.toml", "telemetry.file"),
    ("run --socket /tmp/" + "s" * 120, "--socket"),
    ("run --log-level loud", "--log-level"),
    # ctl (the client): all before the socket is opened
    ("ctl --timeout -1 status", "--timeout"),
    ("ctl --timeout 0 ping", "--timeout"),
    ("ctl move 1:abc", "waypoint 1"),
    ("ctl move 1:nan", "waypoint 1"),
    ("ctl move", "no waypoints"),
    ("ctl append --file {d}/moves.json", "--file"),
    ("ctl append --file {d}/bin.csv", "--file"),
    ("ctl subscribe --decimation 0", "--decimation"),
    ("ctl subscribe --idle -1", "--idle"),
    ("ctl subscribe --count -1", "--count"),
    ("ctl move --profile trapezoid --accel -5 1:1", "--accel"),
    ("ctl --config {d}/kpp.toml status", "axes[0].pid.kpp"),
    ("ctl frobnicate", "frobnicate"),
    # demo
    ("demo --dt 0", "--dt"),
    ("demo --dt 1e-13", "--dt 1e-13: would need"),
    ("demo --out /nonexistent/sub", "--out"),
    ("demo --rt-priority 100", "--rt-priority"),
    ("demo --bus carrier-pigeon", "--bus"),
    # bench
    ("bench", "WHAT"),
    ("bench loop --period 0", "--period"),
    ("bench loop --duration inf", "--duration"),
    ("bench loop --duration 1e12", "--duration: would need"),
    ("bench loop --priority 120", "--priority"),
    ("bench loop --json /nonexistent/r.json", "--json"),
    ("bench loop --plot {d}/h.txt", "--plot"),
    ("bench loop --cpu 9999", "--cpu"),
    ("bench daemon --samples {d}/s.csv", "--samples"),
    ("bench daemon --path fats", "--path: unknown exchange 'fats'; did you mean 'fast'?"),
    ("bench daemon --config {d}/kpp.toml", "axes[0].pid.kpp"),
    ("bench daemon --idle -1", "--idle"),
    # no such command
    ("frobnicate", "frobnicate"),
]


def listing(d: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(d)), p.stat().st_size) for p in d.rglob("*"))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("bad-input")
    make_files(d)
    return d


@pytest.fixture(autouse=True)
def no_bus(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bad input must be refused before any bus is opened: opening one fails the test."""
    def refuse(*a: object, **k: object) -> None:
        raise AssertionError("a bus was opened for bad input")

    import servo_rt.bus
    import servo_rt.cli.cmd_plant

    monkeypatch.setattr(servo_rt.bus, "open_bus", refuse)
    monkeypatch.setattr(servo_rt.cli.cmd_plant, "open_bus", refuse)


def test_the_table_has_at_least_40_cases_and_covers_every_subcommand() -> None:
    commands = {argv.split()[0] for argv, _ in CASES}
    assert len(CASES) >= 40
    assert {"plan", "plot", "paper", "sim", "plant", "run", "ctl", "demo", "bench"} <= commands


@pytest.mark.parametrize(("argv", "needle"), CASES, ids=[c[0][:60] for c in CASES])
def test_bad_input(folder: Path, monkeypatch: pytest.MonkeyPatch,
                   capsys: pytest.CaptureFixture[str], argv: str, needle: str) -> None:
    monkeypatch.chdir(folder)
    before = listing(folder)
    rc = main([a.replace("{d}", str(folder)) for a in argv.split()])
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert ": error: " in err and "Traceback" not in err
    assert needle.replace("{d}", str(folder)) in err, err
    assert out == ""
    assert listing(folder) == before
    assert not NOWHERE.exists()


def test_a_daemon_config_whose_ring_does_not_fit_is_refused(monkeypatch: pytest.MonkeyPatch,
                                                            tmp_path: Path, capsys) -> None:
    import servo_rt.inputs

    monkeypatch.setattr(servo_rt.inputs, "available_memory", lambda: 100_000_000)
    cfg = tmp_path / "ring.toml"
    cfg.write_text(AXIS.replace("ring_s = 10.0", "ring_s = 3600.0"))
    assert main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert f"{cfg}: telemetry.ring_s: would need 7.2e+06 ring samples" in err


def run_without_matplotlib(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    code = textwrap.dedent(f"""
        import sys
        sys.modules["matplotlib"] = None       # import matplotlib raises ImportError
        from servo_rt.cli.main import main
        sys.exit(main({argv!r}))
    """)
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                          text=True, timeout=120, check=False)


def test_without_matplotlib_paper_prints_and_writes_its_numbers(tmp_path: Path) -> None:
    r = run_without_matplotlib(["paper", "fig9", "--out", str(tmp_path / "p")], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "septic_ff_pid" in r.stdout and "resid rms" in r.stdout
    assert (tmp_path / "p" / "fig9.json").is_file()
    assert not (tmp_path / "p" / "fig9.png").exists()
    assert r.stderr.count("\n") == 1 and "pip install 'servo-rt[plot]'" in r.stderr


def test_without_matplotlib_plan_writes_its_csv_and_plot_refuses(tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    r = run_without_matplotlib(["plan", str(NINE), "--out", str(out), "--plot",
                                str(tmp_path / "o.png")], tmp_path)
    assert r.returncode == 0, r.stderr
    assert out.is_file() and not (tmp_path / "o.png").exists()
    assert "pip install 'servo-rt[plot]'" in r.stderr and "Traceback" not in r.stderr
    r = run_without_matplotlib(["plot", str(out)], tmp_path)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "pip install 'servo-rt[plot]'" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.csv"]


def test_a_closed_stdout_ends_quietly(tmp_path: Path) -> None:
    """`servo-rt plan x.csv | head -1`: no traceback, status 141 (128 + SIGPIPE)."""
    p = subprocess.Popen([sys.executable, "-m", "servo_rt.cli.main", "plan", str(NINE), "--dt",
                          "1e-4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
                         env={**os.environ, "PYTHONUNBUFFERED": "0"})
    assert p.stdout is not None and p.stderr is not None
    assert p.stdout.readline().startswith(b"t,q,v,a,j,s")
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == EXIT_BROKEN_PIPE == 141
    assert err == ""
