"""Several buses in the daemon's configuration ([[buses]], axes' bus = and fault_group) and the
per-bus load check with its proposal, against the worst-case frame length written out here
(8n + 47 + floor((34 + 8n - 1) / 4) bits for n data bytes, standard ID)."""
from __future__ import annotations

import copy
import tomllib
from typing import Any

import pytest

from servo_rt.bus.plan import bits_per_cycle, fits, propose
from servo_rt.daemon.config import example_config_path, parse_config
from servo_rt.errors import InputError


def frame(n: int) -> int:
    return 8 * n + 47 + (34 + 8 * n - 1) // 4


# per axis in CST: RPDO1 4 bytes; TPDO1 6, TPDO2 6, TPDO3 8 every 2nd SYNC; per bus SYNC 1 byte
AXIS_BITS = frame(4) + frame(6) + frame(6) + frame(8) / 2
SYNC_BITS = frame(1)


@pytest.fixture
def doc() -> dict[str, Any]:
    return tomllib.loads(example_config_path().read_text())


def robot(doc: dict[str, Any], n: int, buses: int, period_s: float) -> dict[str, Any]:
    d = copy.deepcopy(doc)
    base = d.pop("bus")
    d["buses"] = [{**base, "name": f"can{b}"} for b in range(buses)]
    d["loop"]["period_s"] = period_s
    d["axes"] = []
    for i in range(n):
        ax = copy.deepcopy(doc["axes"][0])
        ax.update(name=f"j{i + 1}", node_id=1 + i % 2 if buses > 1 else i + 1,
                  bus=f"can{i * buses // n}")
        d["axes"].append(ax)
    return d


def test_one_axis_costs_what_the_frame_formula_says(doc: dict[str, Any]) -> None:
    cfg = parse_config(doc, "axis.toml")
    assert bits_per_cycle(cfg.axes) == pytest.approx(SYNC_BITS + AXIS_BITS)
    assert bits_per_cycle(cfg.axes * 3) == pytest.approx(SYNC_BITS + 3 * AXIS_BITS)
    [f] = fits(cfg)
    assert f.capacity == pytest.approx(1_000_000 * 0.0005) and f.load < 1.0


def test_a_six_axis_arm_on_three_buses_fits_at_1_khz(doc: dict[str, Any]) -> None:
    cfg = parse_config(robot(doc, 6, 3, 0.001), "robot.toml")
    assert [b.name for b in cfg.buses] == ["can0", "can1", "can2"]
    assert [cfg.bus_of(ax).name for ax in cfg.axes] == ["can0"] * 2 + ["can1"] * 2 + ["can2"] * 2
    loads = fits(cfg)
    assert [f.axes for f in loads] == [("j1", "j2"), ("j3", "j4"), ("j5", "j6")]
    assert all(f.bits == pytest.approx(SYNC_BITS + 2 * AXIS_BITS) for f in loads)


def test_a_bus_that_does_not_fit_says_by_how_much_and_what_would(doc: dict[str, Any]) -> None:
    with pytest.raises(InputError) as e:
        parse_config(robot(doc, 6, 3, 0.0005), "robot.toml")
    msg = str(e.value)
    need = SYNC_BITS + 2 * AXIS_BITS
    assert f"buses[0] ('can0'): the cyclic traffic of 2 axes (j1, j2) needs {need:.0f} bit" in msg
    assert f"{need - 500:.0f} more than a 500 us cycle at 1000000 bit/s" in msg
    # two axes do not fit 500 bits: one per bus, six buses; or 1 ms
    assert "6 buses at 1000000 bit/s would fit: bus 1: j1; bus 2: j2" in msg
    assert f"period of at least {need:.0f} us" in msg


def test_propose_packs_axes_in_order(doc: dict[str, Any]) -> None:
    cfg = parse_config(doc, "axis.toml")
    axes = [cfg.axes[0]] * 5
    cap = 1_000_000 * 0.002            # 2000 bits: floor((2000 - SYNC) / AXIS) axes per bus
    per = int((cap - SYNC_BITS) // AXIS_BITS)
    groups = propose(axes, 1_000_000, 0.002)
    assert [len(g) for g in groups] == [per] * (5 // per) + ([5 % per] if 5 % per else [])


def test_buses_and_axes_refer_to_each_other_by_name(doc: dict[str, Any]) -> None:
    d = robot(doc, 2, 2, 0.001)
    d["axes"][1]["bus"] = "cam1"
    with pytest.raises(InputError, match=r"axes\[1\]\.bus: no bus named 'cam1'; did you mean "
                                         r"'can1'\?"):
        parse_config(d, "robot.toml")
    d = robot(doc, 2, 2, 0.001)
    d["axes"][1]["bus"] = "can0"        # node-ID 2 vs 1 ... make them equal
    d["axes"][1]["node_id"] = d["axes"][0]["node_id"]
    with pytest.raises(InputError, match=r"axes\[1\]\.node_id: 1 is already axes\[0\]'s "
                                         r"node-ID on bus 'can0'"):
        parse_config(d, "robot.toml")
    d["axes"][1]["bus"] = "can1"        # the same node-ID on another bus is fine
    assert parse_config(d, "robot.toml").axes[1].node_id == 1
    d2 = copy.deepcopy(d)
    d2["bus"] = doc["bus"]
    with pytest.raises(InputError, match=r"buses: give \[bus\] \(one bus\) or \[\[buses\]\]"):
        parse_config(d2, "robot.toml")
    d3 = copy.deepcopy(d)
    del d3["buses"][1]["name"]
    with pytest.raises(InputError, match=r"buses\[1\]\.name: missing"):
        parse_config(d3, "robot.toml")
    d4 = copy.deepcopy(d)
    d4["axes"][0]["fault_group"] = 2
    assert [a.fault_group for a in parse_config(d4, "robot.toml").axes] == [2, 0]
