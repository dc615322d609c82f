"""Bus choice (vcan0, else a network namespace, else the reason) and the config rewrite."""
from __future__ import annotations

from pathlib import Path

from servo_rt.daemon.config import load_config
from servo_rt.demo.bus import axis_config_for, choose_bus
from servo_rt.demo.session import data_file


def fake_net(tmp_path: Path, state: str | None) -> Path:
    d = tmp_path / "net"
    (d / "lo").mkdir(parents=True)
    if state is not None:
        (d / "vcan0").mkdir()
        (d / "vcan0" / "operstate").write_text(state + "\n")
    return d


def test_vcan0_first(tmp_path: Path) -> None:
    b = choose_bus(sys_net=fake_net(tmp_path, "unknown"), netns_check=lambda: None)
    assert (b.kind, b.interface, b.channel) == ("socketcan", "socketcan", "vcan0")


def test_netns_without_vcan0(tmp_path: Path) -> None:
    b = choose_bus(sys_net=fake_net(tmp_path, None), netns_check=lambda: None)
    assert (b.kind, b.interface, b.channel) == ("netns", "udp_multicast", "239.74.163.2")


def test_nothing_says_what_is_missing(tmp_path: Path) -> None:
    b = choose_bus(sys_net=fake_net(tmp_path, None), netns_check=lambda: "needs root")
    assert not b.usable
    assert "no vcan0 interface" in b.missing and "modprobe vcan" in b.missing
    assert "needs root" in b.missing
    down = choose_bus(sys_net=fake_net(tmp_path / "x", "down"), netns_check=lambda: "no")
    assert "vcan0 exists but is down" in down.missing


def test_forced_choices(tmp_path: Path) -> None:
    net = fake_net(tmp_path, "up")
    assert choose_bus("netns", sys_net=net, netns_check=lambda: None).kind == "netns"
    assert choose_bus("vcan", sys_net=fake_net(tmp_path / "y", None),
                      netns_check=lambda: None).kind == "none"


def test_axis_config_for_socketcan(tmp_path: Path) -> None:
    text = data_file("axis-sim.toml").read_text()
    new = axis_config_for(text, "socketcan", "vcan0")
    p = tmp_path / "axis.toml"
    p.write_text(new)
    cfg, ref = load_config(p), load_config(data_file("axis-sim.toml"))
    assert (cfg.bus.interface, cfg.bus.channel) == ("socketcan", "vcan0")
    assert cfg.axes == ref.axes and cfg.loop == ref.loop
    assert new.count("\n") == text.count("\n")          # comments and layout kept
