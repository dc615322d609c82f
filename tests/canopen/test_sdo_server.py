"""The drive's SDO server: hand-built requests in, expected responses and abort codes out."""
from __future__ import annotations

import struct

import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive import DriveConfig, RigidInertia, SimulatedDrive

NODE = 1
RX, TX = 0x600 + NODE, 0x580 + NODE


@pytest.fixture
def drive() -> SimulatedDrive:
    d = SimulatedDrive(NODE, DriveConfig(), RigidInertia())
    d.boot(0.0)
    return d


def sdo(d: SimulatedDrive, req: bytes) -> bytes | None:
    out = [data for cob, data in d.handle(RX, req, 0.0) if cob == TX]
    return out[0] if out else None


def abort_code(resp: bytes | None) -> int:
    assert resp is not None and resp[0] == 0x80, resp
    return struct.unpack_from("<I", resp, 4)[0]


def test_expedited_read_identity_and_statusword(drive: SimulatedDrive) -> None:
    assert sdo(drive, bytes.fromhex("4018100200000000")) == bytes.fromhex("4318100202040000")
    # switch on disabled + remote bit 9: 0x0240
    assert sdo(drive, bytes.fromhex("4041600000000000")) == bytes.fromhex("4B41600040020000")


def test_expedited_write_and_readback(drive: SimulatedDrive) -> None:
    assert sdo(drive, bytes.fromhex("2F60600008000000")) == bytes.fromhex("6060600000000000")
    assert sdo(drive, bytes.fromhex("4061600000000000")) == bytes.fromhex("4F61600008000000")


def test_segmented_upload_of_device_name(drive: SimulatedDrive) -> None:
    resp = sdo(drive, bytes.fromhex("4008100000000000"))
    assert resp is not None and resp[0] == 0x41
    size = struct.unpack_from("<I", resp, 4)[0]
    got, toggle = b"", 0
    while True:
        seg = sdo(drive, bytes((0x60 | toggle << 4,)) + bytes(7))
        assert seg is not None and (seg[0] >> 5) == 0 and (seg[0] >> 4) & 1 == toggle
        n = (seg[0] >> 1) & 7
        got += seg[1:8 - n]
        toggle ^= 1
        if seg[0] & 1:
            break
    assert size == len(got) and got == b"servo-rt simulated harmonic drive"


def test_segmented_download_of_u32(drive: SimulatedDrive) -> None:
    # 0x1006 = 1000 us via segmented transfer: initiate with size 4, one last segment
    assert sdo(drive, bytes.fromhex("2106100004000000")) == bytes.fromhex("6006100000000000")
    seg = bytes((0x00 | 3 << 1 | 1,)) + (1000).to_bytes(4, "little") + bytes(3)
    assert sdo(drive, seg) == bytes.fromhex("2000000000000000")
    assert drive.od.get(0x1006) == 1000


def test_segmented_toggle_error_aborts(drive: SimulatedDrive) -> None:
    sdo(drive, bytes.fromhex("4008100000000000"))
    assert abort_code(sdo(drive, bytes.fromhex("7000000000000000"))) == 0x05030000


@pytest.mark.parametrize("req,code", [
    ("4000200000000000", 0x06020000),     # upload of a missing object
    ("4018100700000000", 0x06090011),     # missing sub-index
    ("2B41600000000000", 0x06010002),     # write the read-only statusword
    ("2F60600003000000", 0x06090030),     # mode 3 (profile velocity) not supported
    ("2B726000409C0000", 0x06090031),     # max torque 0x6072 = 40000 > 32767
    ("2340600000000000", 0x06070012),     # 4 bytes into a u16
    ("2F40600001000000", 0x06070013),     # 1 byte into a u16
    ("6000000000000000", 0x05040001),     # upload segment without initiate
    ("C040600000000000", 0x05040001),     # block download: not supported
    ("E000000000000000", 0x05040001),     # reserved command specifier
])
def test_aborts(drive: SimulatedDrive, req: str, code: int) -> None:
    assert abort_code(sdo(drive, bytes.fromhex(req))) == code


def test_abort_names_the_object(drive: SimulatedDrive) -> None:
    assert sdo(drive, bytes.fromhex("4000200000000000")) == bytes.fromhex("8000200000000206")


def test_wrong_dlc_is_counted_and_dropped(drive: SimulatedDrive) -> None:
    assert drive.handle(RX, bytes.fromhex("40416000"), 0.0) == []
    assert drive.sdo.stats.dropped == 1 and drive.stats.frames_dropped == 1
    # the server still answers afterwards
    assert sdo(drive, bytes.fromhex("4041600000000000")) is not None


def test_client_abort_ends_transfer_without_answer(drive: SimulatedDrive) -> None:
    sdo(drive, bytes.fromhex("4008100000000000"))
    assert sdo(drive, bytes.fromhex("8008100000000405")) is None
    assert abort_code(sdo(drive, bytes.fromhex("6000000000000000"))) == 0x05040001


def test_pdo_mapping_rules(drive: SimulatedDrive) -> None:
    w = lambda i, s, v, n=4: sdo(drive, f.sdo_initiate_download(i, s, v.to_bytes(n, "little")))
    # entry of a valid PDO: device state
    assert abort_code(w(0x1A00, 1, 0x60640020)) == 0x08000022
    assert w(0x1800, 1, 0x80000181)[0] == 0x60          # invalidate
    assert abort_code(w(0x1A00, 1, 0x60640020)) == 0x08000022   # sub 0 still 2
    assert w(0x1A00, 0, 0, 1)[0] == 0x60
    assert abort_code(w(0x1A00, 1, 0x10000020)) == 0x06040041    # device type: not mappable
    assert abort_code(w(0x1A00, 1, 0x20000020)) == 0x06020000    # no such object
    assert abort_code(w(0x1A00, 1, 0x60640010)) == 0x06040041    # wrong length
    for s, e in enumerate((0x60640020, 0x606C0020, 0x60410010), 1):
        assert w(0x1A00, s, e)[0] == 0x60
    assert abort_code(w(0x1A00, 0, 3, 1)) == 0x06040042          # 80 bits > 64
    assert w(0x1A00, 0, 2, 1)[0] == 0x60
    assert w(0x1800, 1, 0x00000181)[0] == 0x60          # valid again
    assert abort_code(w(0x1800, 1, 0x00000190)) == 0x06090030    # change COB-ID while valid
