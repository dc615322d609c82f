"""``servo-rt plant --eds``: the drive answers with the dictionary of another device's EDS
(read here with python canopen's own EDS parser as the reference), refuses what it lacks,
maps what it allows, runs the modes of its 0x6502; the C cycle equals the Python drive."""
from __future__ import annotations

import dataclasses
import struct
import subprocess
import sys
from importlib.resources import files
from pathlib import Path
from typing import Any

import canopen
import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive import DriveConfig

from .test_drivecycle import N, assert_same, both, start_and_enable

EDS = {name: str(files("servo_rt.data") / "eds" / f"{name}.eds")
       for name in ("csp-csv-cst", "pp-pv-ip", "four-pdo-noscale")}


def cfg(name: str, **kw: Any) -> DriveConfig:
    """The device of EDS ``name`` (no wall-time SYNC watchdog: judged in SYNCs)."""
    return dataclasses.replace(DriveConfig(**{"sync_timeout_us": 0, **kw}), eds=EDS[name])


def sdo_reply(r: Any, req: bytes) -> bytes:
    r.rx(0x600 + N, req)
    return [d for c, d in r.sent if c == 0x580 + N][-1]


def abort_code(reply: bytes) -> int:
    assert reply[0] == 0x80, reply.hex()
    return int(struct.unpack("<I", reply[4:8])[0])


@pytest.mark.parametrize("name", sorted(EDS))
def test_every_eds_object_is_answered_with_its_default_and_others_abort(name: str) -> None:
    ref = canopen.objectdictionary.import_od(EDS[name], N)
    seen: dict[tuple[int, int], bytes] = {}

    def script(r: Any) -> None:
        for index in ref:
            obj = ref[index]
            subs = obj.values() if hasattr(obj, "values") else [obj]
            for v in subs:
                if v.data_type == 0x0009 or v.access_type == "wo":
                    continue
                seen[(v.index, v.subindex)] = sdo_reply(r, f.sdo_initiate_upload(v.index,
                                                                                  v.subindex))
        seen[(0x2FFF, 0)] = sdo_reply(r, f.sdo_initiate_upload(0x2FFF, 0))
        seen[(0x6071, 9)] = sdo_reply(r, f.sdo_initiate_upload(0x6071, 9))

    a, b = both(script, cfg(name))
    assert_same(a, b)
    assert abort_code(seen.pop((0x2FFF, 0))) == 0x06020000
    assert abort_code(seen.pop((0x6071, 9))) in (0x06020000, 0x06090011)
    for (index, sub), reply in seen.items():
        v = ref[index] if sub == 0 and not hasattr(ref[index], "values") else ref[index][sub]
        if index in (0x6041, 0x6064, 0x606C, 0x6077, 0x6061, 0x1001, 0x603F):
            continue                       # live values
        assert reply[0] & 0xE0 == 0x40, (hex(index), sub, reply.hex())
        size = 4 - ((reply[0] >> 2) & 3)
        got = int.from_bytes(reply[4:4 + size], "little", signed=v.data_type in (2, 3, 4))
        assert got == v.default, (hex(index), sub)


def test_modes_are_those_of_0x6502_that_the_drive_runs() -> None:
    def script(r: Any) -> None:
        r.csp = sdo_reply(r, f.sdo_initiate_download(0x6060, 0, b"\x08"))
        r.pp = sdo_reply(r, f.sdo_initiate_download(0x6060, 0, b"\x01"))
        r.ip = sdo_reply(r, f.sdo_initiate_download(0x6060, 0, b"\x07"))
        r.display = sdo_reply(r, f.sdo_initiate_upload(0x6061, 0))
        r.no_torque = sdo_reply(r, f.sdo_initiate_upload(0x6071, 0))

    a, b = both(script, cfg("pp-pv-ip"))
    assert_same(a, b)
    assert abort_code(a.csp) == 0x06090030        # 0x6502 = PP, PV, HM, IP
    assert abort_code(a.pp) == 0x06090030         # listed, but the simulator runs no PP
    assert a.ip[0] == 0x60 and a.display[4] == 7
    assert abort_code(a.no_torque) == 0x06020000


def test_four_pdos_each_way_and_mapping_limited_by_the_eds() -> None:
    def script(r: Any) -> None:
        for n in range(4):                 # every TPDO synchronous
            sdo_reply(r, f.sdo_initiate_download(0x1800 + n, 2, b"\x01"))
        # RPDO4: disable, clear, map the statusword (ro, not receivable) -> refused
        sdo_reply(r, f.sdo_initiate_download(0x1403, 1, struct.pack("<I", 0x80000503)))
        sdo_reply(r, f.sdo_initiate_download(0x1603, 0, b"\x00"))
        r.ro = sdo_reply(r, f.sdo_initiate_download(0x1603, 1, struct.pack("<I", 0x60410010)))
        r.ok = sdo_reply(r, f.sdo_initiate_download(0x1603, 1, struct.pack("<I", 0x60B20010)))
        r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        r.sync()

    a, b = both(script, cfg("four-pdo-noscale"))
    assert_same(a, b)
    assert abort_code(a.ro) == 0x06040041
    assert a.ok[0] == 0x60
    assert {c for c, _ in a.sent if 0x180 < c < 0x500} == {0x181, 0x281, 0x381, 0x481}


def test_a_device_without_scaling_objects_reports_in_the_configured_counts() -> None:
    def script(r: Any) -> None:
        sdo_reply(r, f.sdo_initiate_download(0x6060, 0, b"\x0a"))
        for n in range(4):
            sdo_reply(r, f.sdo_initiate_download(0x1800 + n, 2, b"\x01"))
        start_and_enable(r)
        for _ in range(200):
            r.rx(0x201, struct.pack("<Hb", 0x0F, 10))      # RPDO1: controlword + mode
            r.rx(0x301, struct.pack("<h", 100))            # RPDO2: target torque 0x6071
            r.sync()

    a, b = both(script, cfg("four-pdo-noscale", encoder_counts=4096))
    assert_same(a, b)
    last = a.records[-1]
    assert last.position_counts == round(last.motor_q / (2 * 3.141592653589793) * 4096)
    assert last.motor_q > 0


def test_plant_cli_rejects_an_eds_it_cannot_run(tmp_path: Any) -> None:
    bad = tmp_path / "bad.eds"
    text = Path(EDS["pp-pv-ip"]).read_text().replace("[6041]", "[6041x]")
    bad.write_text(text)
    r = subprocess.run([sys.executable, "-m", "servo_rt.cli.main", "plant", "--eds", str(bad),
                        "--interface", "virtual"], check=False, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "0x6041:0" in r.stderr and str(bad) in r.stderr


@pytest.mark.parametrize("text", ["hello\nworld\n", ("[1000]\nDataType=0x0007\n"
                                  "ObjectType=0x7\nAccessType=ro\nDefaultValue=zz\n")])
def test_plant_cli_names_an_unreadable_eds_in_one_line(tmp_path: Any, text: str) -> None:
    bad = tmp_path / "x.eds"
    bad.write_text(text)
    r = subprocess.run([sys.executable, "-m", "servo_rt.cli.main", "plant", "--eds", str(bad),
                        "--interface", "virtual"], check=False, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"servo-rt plant: error: {bad}")


def test_event_driven_tpdos_go_out_when_their_data_change() -> None:
    """The EDS's TPDOs are of type 255 (event-driven): sent once when the node starts, then
    at a SYNC only if their data changed (the statusword TPDO on each transition, the
    position TPDO while the drive moves)."""
    def script(r: Any) -> None:
        sdo_reply(r, f.sdo_initiate_download(0x6060, 0, b"\x0a"))
        start_and_enable(r)
        for _ in range(5):
            r.rx(0x201, struct.pack("<Hb", 0x0F, 10))
            r.rx(0x301, struct.pack("<h", 0))
            r.sync()
        r.rest = len([c for c, _ in r.sent if c == 0x281])
        for _ in range(5):
            r.rx(0x201, struct.pack("<Hb", 0x0F, 10))
            r.rx(0x301, struct.pack("<h", 200))
            r.sync()

    a, b = both(script, cfg("four-pdo-noscale"))
    assert_same(a, b)
    sw = [struct.unpack("<H", d[:2])[0] for c, d in a.sent if c == 0x181]
    assert [x & 0x6F for x in sw] == [0x21, 0x23, 0x27]     # one per transition
    assert a.rest == 1                                  # at rest: the position once
    assert len([c for c, _ in a.sent if c == 0x281]) == 1 + 5 - 1   # moving: each SYNC


def test_event_timer_sends_an_unchanged_event_tpdo_every_period() -> None:
    def script(r: Any) -> None:
        sdo_reply(r, f.sdo_initiate_download(0x1800, 5, struct.pack("<H", 10)))   # 10 ms
        r.rx(0x000, f.encode_nmt(f.NmtCommand.START, N))
        for _ in range(100):                  # 50 ms at 0.5 ms, nothing changes
            r.sync()

    a, b = both(script, cfg("four-pdo-noscale"))
    assert_same(a, b)
    # SYNC k = 0 (the start) and then every 10 ms = 20 SYNCs: k = 20, 40, 60, 80
    assert len([c for c, _ in a.sent if c == 0x181]) == 5
