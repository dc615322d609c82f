"""``servo-rt drive inspect``: from an EDS, and live by SDO from the simulated drive on
python-can's ``virtual`` bus; the configuration it prints is one ``servo-rt run`` accepts and
boots with."""
from __future__ import annotations

import time
from dataclasses import replace
from importlib.resources import files
from pathlib import Path

import pytest

from servo_rt.canopen.description import BUNDLED_EDS
from servo_rt.cli.main import main
from servo_rt.daemon.config import load_config

from ..virtual_drive import VirtualDrive

EDS = {n: str(files("servo_rt.data") / "eds" / f"{n}.eds")
       for n in ("csp-csv-cst", "pp-pv-ip", "four-pdo-noscale")}


def inspect(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main(["drive", "inspect", *args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize(("name", "mode", "counts", "lines"), [
    ("csp-csv-cst", "cst", 131072, ["modes 0x6502:    pp, pv, hm, csp, csv, cst",
                                    "  csp  fits: RPDO1 0x6040+0x607A+0x60B2 (64 bit); RPDO2 0x60B1",
                                    "  ip   no: not in 0x6502"]),
    ("pp-pv-ip", "ip", 131072, ["modes 0x6502:    pp, pv, hm, ip", "  no   0x6071:0  CST",
                                "  cst  no: not in 0x6502",
                                "  ip   fits: RPDO1 0x6040+0x60C1:1 (48 bit)"]),
    ("four-pdo-noscale", "cst", 65536, ["  no   0x608F:1  scaling (else the configuration's)",
                                        "  csv  no: not in 0x6502"]),
])
def test_from_the_eds_and_the_block_is_a_valid_configuration(
        capsys, tmp_path: Path, name: str, mode: str, counts: int, lines: list[str]) -> None:
    rc, out, _ = inspect(capsys, "--eds", EDS[name])
    assert rc == 0
    for line in lines:
        assert line in out.splitlines() or any(x.startswith(line) for x in out.splitlines()), line
    rc, block, _ = inspect(capsys, "--eds", EDS[name], "--toml")
    assert rc == 0 and block.lstrip().startswith("# servo-rt configuration")
    (tmp_path / "axis.toml").write_text(block)
    cfg = load_config(tmp_path / "axis.toml")
    ax = cfg.axes[0]
    assert (ax.mode, ax.eds, ax.encoder.counts_per_rev) == (mode, str(Path(EDS[name])), counts)
    assert ("# CHECK: no 0x608F" in block) == (name == "four-pdo-noscale")


def test_bad_arguments_one_line(capsys, tmp_path: Path) -> None:
    rc, _, err = inspect(capsys, "--eds", str(tmp_path / "none.eds"))
    assert rc == 2 and err.count("\n") == 1 and "none.eds" in err
    (tmp_path / "junk.eds").write_text("not an eds\n")
    rc, _, err = inspect(capsys, "--eds", str(tmp_path / "junk.eds"))
    assert rc == 2 and err.count("\n") == 1 and "junk.eds: not a readable EDS/DCF" in err, err
    rc, _, err = inspect(capsys, "--node-id", "3")
    assert rc == 2 and "--node-id: give --interface/--channel too" in err


@pytest.fixture
def drive():  # type: ignore[no-untyped-def]
    d = VirtualDrive()
    yield d
    d.close()


def test_live_node_by_sdo(capsys, drive: VirtualDrive) -> None:
    # the EDS of another device: the answers are the node's own (identity, missing objects)
    del drive.drive.od.objects[0x60B1]                      # this node has no velocity offset
    rc, out, err = inspect(capsys, "--eds", EDS["csp-csv-cst"], "--interface", "virtual",
                           "--channel", drive.channel, "--node-id", "1")
    assert rc == 0, err
    assert "identity 0x1018: vendor_id 0x00000000, product_code 0x00000402" in out
    assert "device:          servo-rt simulated harmonic drive" in out
    assert "  no   0x60B1:0  reference velocity in CSP" in out      # the EDS has it, the node not
    assert "  yes  0x60B2:0  feed-forward in CSP/CSV/IP" in out
    assert "modes 0x6502:    ip, csp, csv, cst" in out               # the node's 0x6502
    rc, _, err = inspect(capsys, "--interface", "virtual", "--channel", drive.channel,
                         "--node-id", "9", "--timeout", "0.6")
    assert rc == 2 and err.count("\n") == 1
    assert "node 9: 0x1000:0 Device type: no answer reading it" in err, err


def test_live_block_boots_the_drive(capsys, tmp_path: Path, drive: VirtualDrive) -> None:
    from servo_rt.daemon.runtime import Daemon

    rc, block, err = inspect(capsys, "--interface", "virtual", "--channel", drive.channel,
                             "--node-id", "1", "--toml")
    assert rc == 0, err
    path = tmp_path / "axis.toml"
    path.write_text(block)
    cfg = load_config(path)
    assert cfg.axes[0].eds == str(Path(BUNDLED_EDS).resolve())
    assert cfg.axes[0].gear_ratio == 100.0 and cfg.axes[0].rated_torque_nm == 1.0
    # in this process: no SCHED_FIFO, no mlockall of pytest, the socket in tmp_path (the
    # e2e test runs `servo-rt run` on such a block unchanged)
    cfg = replace(cfg, loop=replace(cfg.loop, rt_priority=0, mlockall=False, exchange="python",
                                    feedback_timeout_ticks=1000),
                  control=replace(cfg.control, socket=str(tmp_path / "c.sock")))
    bus = drive.client_bus()
    d = Daemon(cfg, bus)
    try:
        d.start(boot_timeout=3.0)
        deadline = time.monotonic() + 10.0
        while drive.drive.stats.syncs < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert drive.drive.stats.syncs >= 50 and drive.drive.stats.tpdo_sent >= 50
    finally:
        d.shutdown(timeout=2.0)
        bus.shutdown()
