"""Configuration: the example loads; every kind of bad input names the file and key path."""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import pytest

from servo_rt.daemon.config import example_config_path, load_config, parse_config
from servo_rt.errors import InputError


@pytest.fixture
def doc() -> dict:
    return tomllib.loads(example_config_path().read_text())


def err(doc: dict) -> str:
    with pytest.raises(InputError) as ei:
        parse_config(doc, "axis.toml")
    return str(ei.value)


def test_example_loads_with_units_and_sides():
    cfg = load_config(example_config_path())
    ax = cfg.axes[0]
    assert cfg.loop.period_s == 0.0005 and cfg.loop.overrun == "catch-up"
    assert ax.mode == "cst" and ax.side == "motor" and ax.encoder.side == "motor"
    assert cfg.control.mode == 0o660
    assert ax.counts_to_rad(ax.encoder.counts_per_rev) == pytest.approx(2 * math.pi)
    assert ax.rad_to_counts(2 * math.pi) == pytest.approx(ax.encoder.counts_per_rev)
    assert ax.feedforward.model == "physical"
    assert cfg.loop.wake_early_us == 50.0


def test_defaults_when_optional_tables_are_missing(doc):
    for key in ("loop", "control", "telemetry"):
        del doc[key]
    cfg = parse_config(doc, "axis.toml")
    assert cfg.loop.period_s == 0.0005 and cfg.control.socket == "/run/servo-rt/control.sock"
    assert cfg.loop.wake_early_us == 0.0          # sleeps to the deadline unless asked


def test_the_brief_example_message(doc):
    doc["axes"][0]["pid"]["kp"] = -1
    assert err(doc) == "axis.toml: axes[0].pid.kp: must be >= 0, got -1"


@pytest.mark.parametrize("path, value, expect", [
    (("loop", "period_s"), 0.0, "axis.toml: loop.period_s: must be >= 1e-05"),
    (("loop", "period_s"), "0.5ms", "axis.toml: loop.period_s: expected a number, got string"),
    (("loop", "overrun"), "later", "axis.toml: loop.overrun: must be one of skip, catch-up"),
    (("loop", "rt_priority"), 100, "axis.toml: loop.rt_priority: must be <= 99"),
    (("loop", "mlockall"), 1, "axis.toml: loop.mlockall: expected true or false"),
    (("loop", "feedback_timeout_ticks"), True, "loop.feedback_timeout_ticks: expected an integer"),
    (("loop", "wake_early_us"), -1, "axis.toml: loop.wake_early_us: must be >= 0"),
    (("loop", "wake_early_us"), 250, "loop.wake_early_us: must be less than half the period"),
    (("control", "mode"), 0o666, "axis.toml: control.mode: must give others no access"),
    (("telemetry", "file"), "run.txt", "telemetry.file: must end in .npz or .csv"),
    (("bus", "bitrate"), 5, "axis.toml: bus.bitrate: must be >= 1000"),
])
def test_bad_values(doc, path, value, expect):
    doc[path[0]][path[1]] = value
    assert expect in err(doc)


@pytest.mark.parametrize("key, value, expect", [
    ("node_id", 0, "axes[0].node_id: must be >= 1, got 0"),
    ("node_id", 128, "axes[0].node_id: must be <= 127"),
    ("mode", "cyclic", "axes[0].mode: must be one of cst, csp"),
    ("side", "gear", "axes[0].side: must be one of motor, link"),
    ("gear_ratio", 0, "axes[0].gear_ratio: must be > 0"),
    ("name", "", "axes[0].name: must be a non-empty name"),
])
def test_bad_axis_values(doc, key, value, expect):
    doc["axes"][0][key] = value
    assert expect in err(doc)


def test_nan_and_inf_are_refused(doc):
    doc["axes"][0]["limits"]["velocity_rad_s"] = float("nan")
    assert "axes[0].limits.velocity_rad_s: must be finite" in err(doc)
    doc["axes"][0]["limits"]["velocity_rad_s"] = float("inf")
    assert "axes[0].limits.velocity_rad_s: must be finite" in err(doc)


def test_unknown_keys_name_their_path(doc):
    d = copy.deepcopy(doc)
    d["loop"]["perod_s"] = 0.001
    assert "axis.toml: loop.perod_s: unknown key" in err(d)
    d = copy.deepcopy(doc)
    d["axes"][0]["limits"]["speed"] = 1
    assert "axes[0].limits.speed: unknown key" in err(d)
    d = copy.deepcopy(doc)
    d["extra"] = {}
    assert "axis.toml: extra: unknown key" in err(d)
    d = copy.deepcopy(doc)
    d["bus"]["colour"] = "blue"
    assert "bus.colour: unknown key" in err(d)


@pytest.mark.parametrize("path", [("bus",), ("axes",), ("axes", 0, "encoder"),
                                  ("axes", 0, "limits"), ("axes", 0, "pid"),
                                  ("axes", 0, "pid", "kp"), ("axes", 0, "limits", "torque_nm"),
                                  ("axes", 0, "node_id"), ("axes", 0, "encoder", "counts_per_rev")])
def test_missing_keys(doc, path):
    t = doc
    for p in path[:-1]:
        t = t[p]
    del t[path[-1]]
    shown = ".".join(str(p) for p in path).replace(".0", "[0]")
    assert f"axis.toml: {shown}: missing (required)" in err(doc)


def test_cross_checks(doc):
    d = copy.deepcopy(doc)
    d["axes"][0]["limits"]["position_max_rad"] = -3000.0
    assert "axes[0].limits.position_max_rad: must be > position_min_rad" in err(d)
    d = copy.deepcopy(doc)
    d["axes"].append(copy.deepcopy(d["axes"][0]))
    assert "axes[1].name: 'joint1' is already axes[0]'s name" in err(d)
    d["axes"][1]["name"] = "joint2"
    assert "axes[1].node_id: 1 is already axes[0]'s node-ID" in err(d)
    d = copy.deepcopy(doc)
    d["axes"][0]["mode"] = "csp"
    assert "axes[0].pid: not used in mode csp" in err(d)
    del d["axes"][0]["pid"]
    # CSP packs controlword + target position + torque offset into one RPDO: it fits
    assert parse_config(d, "axis.toml").axes[0].pid is None
    # two RPDOs do not fit a 0.5 ms cycle at 1 Mbit/s beside three TPDOs
    d["axes"][0]["pdo"] = {
        "rpdo": [{"objects": ["0x6040", "0x60B2"]}, {"objects": ["0x607A"]}],
        "tpdo": [{"objects": ["0x6041", "0x6064"]}, {"objects": ["0x606C", "0x6077"]},
                 {"objects": ["0x2100:1", "0x2100:2"], "transmission": 2}]}
    assert "needs 552 bit per cycle, 52 more than a 500 us cycle" in err(d)
    d.setdefault("loop", {})["period_s"] = 0.001
    assert parse_config(d, "axis.toml").axes[0].pid is None
    d = copy.deepcopy(doc)
    d["axes"][0]["feedforward"]["a4"] = 1e-4
    assert "axes[0].feedforward.a4: give either the physical model" in err(d)
    d = copy.deepcopy(doc)
    d["axes"][0]["feedforward"] = {"enabled": True, "reference": "motor", "a2": 0.1}
    assert "axes[0].feedforward.reference: \"motor\" needs the physical model" in err(d)
    d["axes"][0]["feedforward"] = {"enabled": True}
    assert "axes[0].feedforward: enabled, but neither" in err(d)
    d["axes"][0]["feedforward"] = {"a4": 1e-4, "a2": 0.1}
    ff = parse_config(d, "axis.toml").axes[0].feedforward
    assert ff.model == "gains" and ff.a2 == 0.1 and ff.k == 1.0


def test_wrong_table_types(doc):
    d = copy.deepcopy(doc)
    d["axes"] = {"name": "x"}
    assert "axis.toml: axes: expected one or more [[axes]] tables" in err(d)
    d = copy.deepcopy(doc)
    d["axes"][0]["pid"] = 3
    assert "axis.toml: axes[0].pid: expected a table, got integer" in err(d)


def test_file_errors(tmp_path: Path):
    with pytest.raises(InputError, match=r"nope\.toml: cannot read"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop]\nperiod_s = \n")
    with pytest.raises(InputError, match=r"bad\.toml: invalid TOML: .*line 2"):
        load_config(bad)


def test_pid_params_bridge(doc):
    pytest.importorskip("servo_rt.core")
    cfg = parse_config(doc, "axis.toml")
    p = cfg.axes[0].pid_params(cfg.loop.period_s)
    assert p.kp == cfg.axes[0].pid.kp and p.out_limit == cfg.axes[0].limits.torque_nm
    assert p.dt == 0.0005


def test_the_example_drive_matches_the_example_axis():
    """`servo-rt plant` without --config runs plant-sim.toml, the drive of `servo-rt run`'s
    example axis-sim.toml: same encoder counts, gear ratio and rated torque."""
    from servo_rt.drive.config import DriveConfig, example_plant_config_path

    ax = load_config(example_config_path()).axes[0]
    drive = DriveConfig.load(example_plant_config_path())
    assert drive.encoder_counts == ax.encoder.counts_per_rev == 65536
    assert drive.gear_motor_revs / drive.gear_shaft_revs == ax.gear_ratio
    assert drive.rated_torque_mNm == round(ax.rated_torque_nm * 1000)
    assert drive.plant["model"] == "hd_arm"


def test_a_typo_is_named_not_the_key_it_misses(doc):
    d = copy.deepcopy(doc)
    d["axes"][0]["pid"]["kpp"] = d["axes"][0]["pid"].pop("kp")
    assert err(d).startswith("axis.toml: axes[0].pid.kpp: unknown key; did you mean 'kp'?")
    d = copy.deepcopy(doc)
    d["loop"]["perod_s"] = 0.001
    assert "axis.toml: loop.perod_s: unknown key; did you mean 'period_s'?" in err(d)


def test_friction_table_reaches_the_joints_axis(doc):
    """[axes.friction]: parsed with its defaults, refused outside cst, typos named, and the
    C axis the servo thread ticks carries it (its torque: tests/core/test_friction.py)."""
    from servo_rt.core import FrictionFF
    from servo_rt.daemon.motion import joint_of

    assert parse_config(doc, "axis.toml").axes[0].friction is None
    assert joint_of(parse_config(doc, "axis.toml").axes[0], 0.0005).axis.friction == FrictionFF()
    d = copy.deepcopy(doc)
    d["axes"][0]["friction"] = {"tau_c": 0.02}
    ax = parse_config(d, "axis.toml").axes[0]
    assert (ax.friction.enabled, ax.friction.v_eps, ax.friction.b) == (True, 1.0, 0.0)
    d["axes"][0]["friction"] = {"tau_c": 0.02, "v_eps": 0.5, "b": 1e-5, "enabled": False}
    ax = parse_config(d, "axis.toml").axes[0]
    want = FrictionFF(enabled=False, tau_c=0.02, v_eps=0.5, b=1e-5)
    assert ax.friction_ff() == want == joint_of(ax, 0.0005).axis.friction
    for table, expect in (({"tau_c": -0.1}, "axes[0].friction.tau_c: must be >= 0"),
                          ({"tau_c": 0.02, "v_eps": 0}, "axes[0].friction.v_eps: must be > 0"),
                          ({}, "axes[0].friction.tau_c: missing (required)"),
                          ({"tau_c": 0.02, "tauc": 1}, "axes[0].friction.tauc: unknown key")):
        d["axes"][0]["friction"] = table
        assert expect in err(d)
    d["axes"][0]["friction"] = {"tau_c": 0.02}
    d["axes"][0]["mode"] = "csp"
    del d["axes"][0]["pid"]
    assert "axes[0].friction: not used in mode csp" in err(d)
