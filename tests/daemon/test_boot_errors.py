"""Every boot-time failure is one line naming the node, the object (index:sub and its EDS
name), the abort code and its meaning, and the drive stays disabled; the CLI turns it into
exit status 2 without a traceback. The drive is the simulated drive in-process on python-can's
``virtual`` bus (tests/virtual_drive.py); the EDS given to the daemon claims what the device
does not do, as a wrong or outdated EDS of a real drive would."""
from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from servo_rt.canopen.description import BUNDLED_EDS
from servo_rt.cia402.statemachine import State, state_from_statusword
from servo_rt.daemon.config import SdoWrite, example_config_path, load_config
from servo_rt.daemon.runtime import Daemon
from servo_rt.errors import InputError

from ..virtual_drive import VirtualDrive

EXTRA_OBJECT = """
[6081]
ParameterName=Profile velocity
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=0x0
PDOMapping=1
"""


def edited_eds(tmp_path: Path, *, extra: str = "", rw_6076: bool = False,
               no_605a_limit: bool = False) -> str:
    """The simulated drive's EDS with an object it does not have, 0x6076 claimed rw, or
    0x605A without its limits."""
    text = Path(BUNDLED_EDS).read_text()
    if no_605a_limit:
        text, n = re.subn(r"(\[605A\]\n(?:[^\[\n]+\n)*?)LowLimit=0\nHighLimit=8\n", r"\1", text)
        assert n == 1
    if rw_6076:
        text = re.sub(r"(\[6076\]\nParameterName=Motor rated torque\nObjectType=0x7\n"
                      r"DataType=0x0007\n)AccessType=ro", r"\1AccessType=rw", text)
        assert "AccessType=rw\nDefaultValue=0x3E8" in text
    path = tmp_path / "claimed.eds"
    path.write_text(text + extra)
    return str(path)


@pytest.fixture
def drive() -> Any:
    d = VirtualDrive()
    yield d
    d.close()


def boot(tmp_path: Path, drive: VirtualDrive, *, node_id: int = 1, eds: str = "",
         sdo: tuple[SdoWrite, ...] = (), mode: str = "cst") -> str:
    cfg = load_config(str(example_config_path()))
    cfg = replace(cfg, buses=(replace(cfg.bus, interface="virtual", channel=drive.channel),),
                  loop=replace(cfg.loop, rt_priority=0, mlockall=False, exchange="python"),
                  control=replace(cfg.control, socket=str(tmp_path / "ctl.sock")))
    ax = replace(cfg.axes[0], node_id=node_id, eds=eds, sdo=sdo, mode=mode)
    cfg = replace(cfg, axes=(ax if mode == "cst" else replace(ax, pid=None),))
    bus = drive.client_bus()
    d = Daemon(cfg, bus)
    try:
        with pytest.raises(InputError) as ei:
            d.start(boot_timeout=1.5)
        # the failed start closed the masters it opened (their receive threads end)
        assert all(al.link.master._notifier is None for al in d.links)
    finally:
        d.shutdown(timeout=2.0)
        bus.shutdown()
    msg = str(ei.value)
    assert "\n" not in msg
    # left disabled: never past switch-on disabled / ready to switch on, no PDO ever applied
    sw = int(drive.drive.od.get(0x6041))
    assert state_from_statusword(sw) in (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON)
    return msg


def test_missing_object(tmp_path: Path, drive: VirtualDrive) -> None:
    eds = edited_eds(tmp_path, extra=EXTRA_OBJECT)
    msg = boot(tmp_path, drive, eds=eds, sdo=(SdoWrite(0x6081, 0, 1000),))
    assert msg.endswith("node 1: 0x6081:0 Profile velocity: SDO abort 0x06020000 (Object does "
                        "not exist) writing 1000"), msg
    assert msg.startswith("drive 1 (joint1) on virtual:")


def test_read_only_object(tmp_path: Path, drive: VirtualDrive) -> None:
    eds = edited_eds(tmp_path, rw_6076=True)
    msg = boot(tmp_path, drive, eds=eds, sdo=(SdoWrite(0x6076, 0, 500),))
    assert msg.endswith("node 1: 0x6076:0 Motor rated torque: SDO abort 0x06010002 (Attempt to "
                        "write a read only object) writing 500"), msg


def test_value_out_of_range(tmp_path: Path, drive: VirtualDrive) -> None:
    # the device's quick stop option code takes 0..8; an EDS without the limits lets 100 by
    # (with them, the configuration is refused before anything is sent: test_config_eds)
    eds = edited_eds(tmp_path, no_605a_limit=True)
    msg = boot(tmp_path, drive, eds=eds, sdo=(SdoWrite(0x605A, 0, 100),))
    assert msg.endswith("node 1: 0x605A:0 Quick stop option code: SDO abort 0x06090031 (Value "
                        "of parameter written too high) writing 100"), msg


def test_wrong_device_type(tmp_path: Path, drive: VirtualDrive) -> None:
    drive.drive.od.var(0x1000).default = 0x00030191      # a CiA 401 I/O module
    msg = boot(tmp_path, drive)
    assert msg.endswith("node 1: 0x1000:0 Device type: the node reports 0x00030191 (device "
                        "profile 401), not a CiA 402 drive"), msg


def test_no_sdo_answer(tmp_path: Path, drive: VirtualDrive) -> None:
    drive.drive.sdo.handle = lambda data: None             # boots, then never answers an SDO
    msg = boot(tmp_path, drive)
    assert re.search(r"node 1: 0x1000:0 Device type: no answer reading it \(SDO timeout: ", msg), msg


def test_mode_not_confirmed(tmp_path: Path, drive: VirtualDrive) -> None:
    drive.drive._apply_mode = lambda: None                 # takes 0x6060, never shows it
    msg = boot(tmp_path, drive, mode="csp")
    assert msg.endswith("node 1: 0x6061:0 Modes of operation display: the drive shows mode 10, "
                        "not 8, 1 s after 0x6060:0 Modes of operation = 8"), msg


def test_no_node(tmp_path: Path, drive: VirtualDrive) -> None:
    msg = boot(tmp_path, drive, node_id=5)
    assert msg.endswith("node 5: no boot-up within 1.5 s (1 NMT reset sent)"), msg


def test_the_cli_exits_2_with_one_line(tmp_path: Path, drive: VirtualDrive,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from servo_rt.cli.main import main

    text = example_config_path().read_text()
    text = text.replace('interface = "udp_multicast"', 'interface = "virtual"')
    text = text.replace('channel = "239.74.163.2"', f'channel = "{drive.channel}"')
    text = text.replace("rt_priority = 80", "rt_priority = 0").replace(
        "mlockall = true", "mlockall = false")
    text = text.replace('socket = "/tmp/servo-rt-sim.sock"', f'socket = "{tmp_path}/c.sock"')
    eds = edited_eds(tmp_path, rw_6076=True)
    text = text.replace('mode = "cst" ', f'eds = "{eds}"\nmode = "cst" ')
    text += "\n[[axes.sdo]]\nindex = 0x6076\nvalue = 500\n"
    cfg = tmp_path / "axis.toml"
    cfg.write_text(text)
    assert load_config(cfg).axes[0].sdo[0].index == 0x6076
    capsys.readouterr()
    rc = main(["run", "--config", str(cfg), "--boot-timeout", "1.5", "--log-level", "error"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and err.count("\n") == 1, err
    assert err.startswith("servo-rt run: error: drive 1 (joint1) on virtual:")
    assert err.rstrip().endswith("0x6076:0 Motor rated torque: SDO abort 0x06010002 (Attempt "
                                 "to write a read only object) writing 500")
