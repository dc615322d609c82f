"""Bus layer: worst-case frame lengths (Davis et al. 2007), load check, configuration."""
from __future__ import annotations

import pytest

from servo_rt.bus import BusConfig, CyclicFrame, check_bus_load, frame_bits_worst_case, open_bus
from servo_rt.bus.config import netns_is_private
from servo_rt.canopen.master import default_plan
from servo_rt.errors import InputError


@pytest.mark.parametrize("dlc,ext,bits", [
    (0, False, 55), (1, False, 65), (2, False, 75), (4, False, 95), (6, False, 115),
    (8, False, 135), (8, True, 160), (0, True, 80),
])
def test_worst_case_frame_bits(dlc: int, ext: bool, bits: int) -> None:
    # 8n + 47 + floor((34 + 8n - 1)/4) standard, 8n + 67 + floor((54 + 8n - 1)/4) extended
    assert frame_bits_worst_case(dlc, ext) == bits


def test_default_plan_at_2khz_1mbit() -> None:
    # SYNC 65 + TPDO1 6 B 115 + TPDO2 6 B 115 + TPDO3 8 B 135 + RPDO1 4 B 95 = 525 bit > 500
    with pytest.raises(InputError, match=r"525 bit per cycle \(105.0 %"):
        check_bus_load(default_plan(link_every=1).frames(True), 1_000_000, 0.0005)
    # link data every 2nd SYNC: 390 + 135/2 = 457.5 bit = 91.5 %
    load = check_bus_load(default_plan(link_every=2).frames(True), 1_000_000, 0.0005)
    assert load.load == pytest.approx(457.5 / 500) and load.bits_peak == 525


def test_load_names_frames_and_limit() -> None:
    frames = [CyclicFrame("SYNC", 0), CyclicFrame("TPDO1", 8)]
    assert check_bus_load(frames, 500_000, 0.001).bits_mean == 190
    with pytest.raises(InputError, match="limit 30 %.*TPDO1 135 bit"):
        check_bus_load(frames, 500_000, 0.001, max_load=0.3)


def test_config_errors_name_the_key() -> None:
    with pytest.raises(InputError, match="bus.speed: unknown key"):
        BusConfig.from_mapping({"speed": 1})
    with pytest.raises(InputError, match="bus.interface: 'canx'"):
        BusConfig.from_mapping({"interface": "canx"})
    with pytest.raises(InputError, match="bus.bitrate"):
        BusConfig.from_mapping({"bitrate": 2_000_000})


def test_open_virtual_and_python_can_env(monkeypatch: pytest.MonkeyPatch) -> None:
    bus = open_bus(BusConfig.from_mapping({"interface": "virtual", "channel": "cfg-test"}))
    bus.shutdown()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    cfg = BusConfig()
    assert cfg.resolved()["interface"] == "virtual" and cfg.resolved()["channel"] == "from-env"
    open_bus(cfg).shutdown()


def test_socketcan_is_the_linux_default(monkeypatch: pytest.MonkeyPatch) -> None:
    import can

    monkeypatch.setattr(can.util, "load_file_config", lambda *a, **k: {})
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE"):
        monkeypatch.delenv(k, raising=False)
    assert BusConfig(channel="vcan0").resolved()["interface"] == "socketcan"


def test_udp_multicast_refused_outside_a_private_namespace() -> None:
    if netns_is_private():
        pytest.skip("running inside a private namespace")
    with pytest.raises(InputError, match="unshare --net"):
        open_bus(BusConfig("udp_multicast"))
