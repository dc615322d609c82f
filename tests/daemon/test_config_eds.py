"""Per-axis drive description: ``eds``, ``[[axes.sdo]]`` and ``[axes.pdo]`` are checked
against the axis' EDS when the configuration is read, before anything is sent; the PDO plan
derived for each mode holds what the mode needs."""
from __future__ import annotations

import copy
import tomllib
from importlib.resources import files
from pathlib import Path

import pytest

from servo_rt.canopen.description import load
from servo_rt.canopen.master import default_plan
from servo_rt.cia402 import objects as o
from servo_rt.cia402.layout import axis_drive, axis_plan, ip_period
from servo_rt.daemon.config import example_config_path, parse_config
from servo_rt.errors import InputError

EDS = {n: str(files("servo_rt.data") / "eds" / f"{n}.eds")
       for n in ("csp-csv-cst", "pp-pv-ip", "four-pdo-noscale")}


@pytest.fixture
def doc() -> dict:
    return tomllib.loads(example_config_path().read_text())


def axis_doc(doc: dict, eds: str, mode: str, **extra: object) -> dict:
    d = copy.deepcopy(doc)
    ax = d["axes"][0]
    ax.update(eds=eds, mode=mode, **extra)
    if mode != "cst":
        del ax["pid"]
    return d


def err(doc: dict) -> str:
    with pytest.raises(InputError) as ei:
        parse_config(doc, "axis.toml")
    return str(ei.value)


def objects(specs) -> list[tuple[int, ...]]:  # type: ignore[no-untyped-def]
    return [tuple(i for i, _ in p.objects) for p in specs]


def test_default_configuration_keeps_todays_plan(doc) -> None:
    cfg = parse_config(doc, "axis.toml")
    ax = cfg.axes[0]
    assert (ax.eds, ax.sdo, ax.pdo) == ("", (), None)
    drive = axis_drive(ax, "axes[0]", cfg.loop.period_s)
    assert drive.desc.bundled and drive.plan == default_plan(o.Mode.CST, 2)
    assert drive.ip_period == (5, -4)                   # 0x60C2 = 0.5 ms, written at boot


def test_relative_eds_is_found_beside_the_config_file(doc, tmp_path: Path) -> None:
    (tmp_path / "drives").mkdir()
    (tmp_path / "drives" / "x.eds").write_text(Path(EDS["csp-csv-cst"]).read_text())
    d = axis_doc(doc, "drives/x.eds", "csp")
    cfg = parse_config(d, str(tmp_path / "axis.toml"))
    assert cfg.axes[0].eds == str(tmp_path / "drives" / "x.eds")
    d["axes"][0]["eds"] = "drives/nope.eds"
    with pytest.raises(InputError, match="nope.eds: no such EDS/DCF file"):
        parse_config(d, str(tmp_path / "axis.toml"))


@pytest.mark.parametrize(("name", "mode", "rpdos", "tpdos"), [
    ("csp-csv-cst", "csp", [(0x6040, 0x607A, 0x60B2), (0x60B1,)], [(0x6041, 0x6064, 0x6077)]),
    ("csp-csv-cst", "csv", [(0x6040, 0x60FF, 0x60B2)], [(0x6041, 0x6064, 0x6077), (0x606C,)]),
    ("csp-csv-cst", "cst", [(0x6040, 0x6071)], [(0x6041, 0x6064, 0x6077), (0x606C,)]),
    ("pp-pv-ip", "ip", [(0x6040, 0x60C1)], [(0x6041, 0x6064, 0x6077), (0x606C,)]),
    ("four-pdo-noscale", "cst", [(0x6040, 0x6071)], [(0x6041, 0x6064, 0x6077), (0x606C,)]),
    ("four-pdo-noscale", "csp", [(0x6040, 0x607A, 0x60B2)],
     [(0x6041, 0x6064, 0x6077), (0x606C,)]),
])
def test_plan_per_mode_from_the_eds(doc, name, mode, rpdos, tpdos) -> None:
    cfg = parse_config(axis_doc(doc, EDS[name], mode), "axis.toml")
    drive = axis_drive(cfg.axes[0], "axes[0]", cfg.loop.period_s)
    assert objects(drive.plan.rpdos) == rpdos and objects(drive.plan.tpdos) == tpdos
    assert all(p.size <= 8 for p in drive.plan.rpdos + drive.plan.tpdos)
    assert drive.ip_period == (5, -4)                   # 0.5 ms = 5 * 10^-4 s
    # no manufacturer object of the simulated drive anywhere
    assert not any(i >= 0x2000 and i < 0x6000 for p in drive.plan.tpdos for i, _ in p.objects)


def test_ip_period_encoding() -> None:
    for period, want in ((0.0005, (5, -4)), (0.001, (1, -3)), (0.004, (4, -3)),
                         (0.00025, (25, -5)), (0.002, (2, -3))):
        value, index = ip_period(period)
        assert (value, index) == want and value * 10.0 ** index == pytest.approx(period)


def test_configured_pdos_and_sdo_writes_with_names(doc) -> None:
    d = axis_doc(doc, EDS["four-pdo-noscale"], "csp", sdo=[
        {"index": 0x6072, "subindex": 0, "value": 1500},
        {"index": 0x605A, "value": -1}])
    d["axes"][0]["pdo"] = {
        "rpdo": [{"objects": ["Controlword", "0x607A"]}, {"objects": ["Torque offset"],
                                                           "cob_id": 0x3F1}],
        "tpdo": [{"objects": ["0x6041", "Position actual value"]},
                 {"objects": ["0x6077"], "transmission": 2}, {"objects": ["0x606C"]},
                 {"objects": ["0x60F4"], "cob_id": "auto"}]}
    assert "needs 598 bit per cycle" in err(d)           # six frames: not in 0.5 ms
    d["loop"]["period_s"] = 0.001
    cfg = parse_config(d, "axis.toml")
    drive = axis_drive(cfg.axes[0], "axes[0]", cfg.loop.period_s)
    assert objects(drive.plan.rpdos) == [(0x6040, 0x607A), (0x60B2,)]
    assert drive.plan.rpdos[1].cob("rpdo", 2, 1) == 0x3F1
    assert drive.plan.tpdos[1].every == 2 and drive.plan.tpdos[3].cob("tpdo", 4, 1) == 0x481
    assert [(i.index, i.sub, v) for i, v in drive.writes] == [(0x6072, 0, 1500), (0x605A, 0, -1)]


@pytest.mark.parametrize(("name", "mode", "change", "message"), [
    ("csp-csv-cst", "csp", {"sdo": [{"index": 0x2FFF, "value": 1}]},
     "axes[0].sdo[0]: object 0x2FFF:0 is not in"),
    ("csp-csv-cst", "csp", {"sdo": [{"index": 0x6041, "value": 1}]},
     "axes[0].sdo[0]: 0x6041:0 Statusword is ro in the EDS (not writable)"),
    ("csp-csv-cst", "csp", {"sdo": [{"index": 0x6060, "value": 300}]},
     "axes[0].sdo[0].value: 300 is out of INTEGER8's range -128..127 for 0x6060:0 Modes"),
    ("pp-pv-ip", "ip", {"sdo": [{"index": 0x60C2, "subindex": 2, "value": 64}]},
     "axes[0].sdo[0].value: 64 is outside -128..63, the EDS' limits of 0x60C2:2 Interpolation"),
    ("csp-csv-cst", "csp", {"sdo": [{"index": 0x6072, "value": "x"}]},
     "axes[0].sdo[0].value: 0x6072:0 Max torque is UNSIGNED16, got 'x'"),
    ("pp-pv-ip", "cst", {}, "axes[0].mode: 'cst', but"),
    ("pp-pv-ip", "csp", {}, "supports pp, pv, hm, ip (0x6502)"),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x6502"]}],
                                    "tpdo": [{"objects": ["0x6041", "0x6064"]}]}},
     "axes[0].pdo.rpdo[0].objects: 0x6502:0 Supported drive modes is not PDO-mappable"),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x6041"]}],
                                    "tpdo": [{"objects": ["0x6041", "0x6064"]}]}},
     "0x6041:0 Statusword is ro in the EDS: an RPDO writes it"),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x607A", "0x60B1"]}],
                                    "tpdo": [{"objects": ["0x6041", "0x6064"]}]}},
     "80 bits mapped"),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x60B2"]}],
                                    "tpdo": [{"objects": ["0x6041", "0x6064"]}]}},
     "mode csp needs 0x607A:0 Target position in an RPDO"),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x607A"]}],
                                    "tpdo": [{"objects": ["0x6041"]}, {"objects": ["0x6064"]}]}},
     "TPDO1 must carry the statusword 0x6041 and the position 0x6064"),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x607A"]}] * 3,
                                    "tpdo": [{"objects": ["0x6041", "0x6064"]}]}},
     "3 RPDOs wanted; "),
    ("csp-csv-cst", "csp", {"pdo": {"rpdo": [{"objects": ["Target torqe"]}],
                                    "tpdo": [{"objects": ["0x6041", "0x6064"]}]}},
     "axes[0].pdo.rpdo[0].objects[0]: no object named 'Target torqe'"),
    ("four-pdo-noscale", "cst", {"pdo": {"rpdo": [{"objects": ["0x6040", "0x6071"]}],
                                         "tpdo": [{"objects": ["0x6041", "0x6064"],
                                                   "transmission": 255}]}},
     "axes[0].pdo.tpdo[0].transmission: servo-rt reads TPDOs synchronously"),
])
def test_bad_drive_description_names_the_key(doc, name, mode, change, message) -> None:
    d = axis_doc(doc, EDS[name], mode, **change)
    assert message in err(d)


def test_manufacturer_objects_only_where_the_eds_has_them(doc) -> None:
    bundled = load("")
    cfg = parse_config(axis_doc(doc, "", "csp"), "axis.toml")
    plan = axis_plan(cfg.axes[0], bundled, "axes[0]")
    assert (o.LINK_STATE, 1) in plan.tpdos[-1].objects            # ours: link data kept
    d = axis_doc(doc, EDS["csp-csv-cst"], "csp")
    d["axes"][0]["pdo"] = {"rpdo": [{"objects": ["0x6040", "0x607A"]}],
                           "tpdo": [{"objects": ["0x6041", "0x6064"]}, {"objects": ["0x2100:1"]}]}
    assert "axes[0].pdo.tpdo[1].objects[0]: object 0x2100 is not in csp-csv-cst.eds" in err(d)
