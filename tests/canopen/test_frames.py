"""Codecs against frames computed by hand from CiA 301 (byte layouts written out below)."""
from __future__ import annotations

import pytest

from servo_rt.canopen import frames as f


def h(s: str) -> bytes:
    return bytes.fromhex(s)


# ---------------------------------------------------------------- NMT
@pytest.mark.parametrize("cmd,node,raw", [
    (f.NmtCommand.START, 5, "0105"),
    (f.NmtCommand.STOP, 127, "027F"),
    (f.NmtCommand.ENTER_PRE_OPERATIONAL, 1, "8001"),
    (f.NmtCommand.RESET_NODE, 0, "8100"),            # all nodes
    (f.NmtCommand.RESET_COMMUNICATION, 3, "8203"),
])
def test_nmt(cmd: f.NmtCommand, node: int, raw: str) -> None:
    assert f.encode_nmt(cmd, node) == h(raw)
    assert f.decode_nmt(h(raw)) == (cmd, node)


@pytest.mark.parametrize("raw", ["01", "010203", "0301", "0180"])
def test_nmt_bad(raw: str) -> None:
    with pytest.raises(f.FrameError):
        f.decode_nmt(h(raw))


# ---------------------------------------------------------------- SYNC
def test_sync_without_and_with_counter() -> None:
    assert f.encode_sync() == b""
    assert f.encode_sync(1) == h("01")
    assert f.encode_sync(240) == h("F0")
    assert f.decode_sync(b"") is None
    assert f.decode_sync(h("05")) == 5
    for bad in ("00", "F1", "0102"):
        with pytest.raises(f.FrameError):
            f.decode_sync(h(bad))


def test_sync_counter_wraps_at_overflow_value() -> None:
    seq, c = [], 1
    for _ in range(7):
        seq.append(c)
        c = f.next_sync_counter(c, 3)
    assert seq == [1, 2, 3, 1, 2, 3, 1]


# ---------------------------------------------------------------- heartbeat
@pytest.mark.parametrize("state,raw", [
    (f.NmtState.BOOTUP, "00"), (f.NmtState.STOPPED, "04"),
    (f.NmtState.OPERATIONAL, "05"), (f.NmtState.PRE_OPERATIONAL, "7F"),
])
def test_heartbeat(state: f.NmtState, raw: str) -> None:
    assert f.encode_heartbeat(state) == h(raw)
    assert f.decode_heartbeat(h(raw)) == state


def test_heartbeat_toggle_bit_ignored_and_bad() -> None:
    assert f.decode_heartbeat(h("85")) == f.NmtState.OPERATIONAL   # node guarding toggle bit
    for bad in ("", "0505", "01"):
        with pytest.raises(f.FrameError):
            f.decode_heartbeat(h(bad))


# ---------------------------------------------------------------- EMCY
def test_emcy() -> None:
    # RPDO timeout 0x8250, error register generic|communication = 0x11, msef 01 02 03 04 05
    e = f.Emcy(0x8250, 0x11, h("0102030405"))
    assert e.encode() == h("5082110102030405")
    assert f.decode_emcy(h("5082110102030405")) == e
    assert f.Emcy(0, 0).encode() == h("0000000000000000")        # error reset
    with pytest.raises(f.FrameError):
        f.decode_emcy(h("508211"))


# ---------------------------------------------------------------- SDO expedited
def test_sdo_expedited_download_request() -> None:
    # controlword 0x6040:00 = 0x000F (2 bytes): ccs=1, n=2, e=1, s=1 -> 0x2B
    assert f.sdo_initiate_download(0x6040, 0, h("0F00")) == h("2B4060000F000000")
    # 0x1017:00 u16 = 100 ms; 0x1006:00 u32 = 500 us -> 0x23; 0x6060 i8 = 10 -> 0x2F
    assert f.sdo_initiate_download(0x1006, 0, (500).to_bytes(4, "little")) == h("23061000F4010000")
    assert f.sdo_initiate_download(0x6060, 0, h("0A")) == h("2F6060000A000000")
    r = f.decode_sdo_request(h("2B4060000F000000"))
    assert (r.cs, r.index, r.sub, r.data, r.expedited) == (1, 0x6040, 0, h("0F00"), True)


def test_sdo_expedited_upload() -> None:
    assert f.sdo_initiate_upload(0x6041, 0) == h("4041600000000000")
    # response: statusword 0x0237 -> scs=2, n=2, e=1, s=1 -> 0x4B
    assert f.sdo_upload_response(0x6041, 0, h("3702")) == h("4B41600037020000")
    r = f.decode_sdo_response(h("4B41600037020000"))
    assert (r.cs, r.index, r.sub, r.data) == (2, 0x6041, 0, h("3702"))
    # identity 0x1018:01 u32 -> 0x43
    r = f.decode_sdo_response(h("4318100178563412"))
    assert (r.index, r.sub, r.data) == (0x1018, 1, h("78563412"))
    assert f.sdo_download_response(0x6040, 0) == h("6040600000000000")


# ---------------------------------------------------------------- SDO segmented
def test_sdo_segmented_upload_frames() -> None:
    text = b"servo-rt drive, 20 b"       # 20 bytes: 7 + 7 + 6
    assert len(text) == 20
    # initiate response: scs=2, e=0, s=1 -> 0x41, size 20 = 0x14
    assert f.sdo_upload_response(0x1008, 0, text) == h("4108100014000000")
    assert f.sdo_upload_segment_request(0) == h("6000000000000000")
    assert f.sdo_upload_segment_request(1) == h("7000000000000000")
    # segments: t=0, n=0, c=0 -> 0x00; t=1 -> 0x10; last: t=0, n=1, c=1 -> 0x03
    assert f.sdo_upload_segment_response(0, text[0:7], False) == h("00") + text[0:7]
    assert f.sdo_upload_segment_response(1, text[7:14], False) == h("10") + text[7:14]
    assert f.sdo_upload_segment_response(0, text[14:], True) == h("03") + text[14:] + h("00")
    r = f.decode_sdo_response(h("03") + text[14:] + h("00"))
    assert (r.cs, r.data, r.last, r.toggle) == (0, text[14:], True, 0)


def test_sdo_segmented_download_frames() -> None:
    data = bytes(range(10))
    # initiate: ccs=1, e=0, s=1 -> 0x21, size 10
    assert f.sdo_initiate_download(0x2000, 1, data) == h("210020010A000000")
    # segment 1: t=0, n=0, c=0 -> 0x00; segment 2: 3 bytes, t=1, n=4, c=1 -> 0x19
    assert f.sdo_download_segment(0, data[:7], False) == h("00") + data[:7]
    assert f.sdo_download_segment(1, data[7:], True) == h("19") + data[7:] + bytes(4)
    r = f.decode_sdo_request(h("19") + data[7:] + bytes(4))
    assert (r.cs, r.data, r.toggle, r.last) == (0, data[7:], 1, True)
    assert f.sdo_download_segment_response(1) == h("3000000000000000")
    r = f.decode_sdo_request(h("210020010A000000"))
    assert (r.size, r.expedited) == (10, False)


def test_sdo_abort() -> None:
    # object 0x2000:00 does not exist: 0x06020000, little-endian
    assert f.sdo_abort(0x2000, 0, f.SdoAbort.NO_OBJECT) == h("8000200000000206")
    r = f.decode_sdo_response(h("8000200000000206"))
    assert (r.cs, r.index, r.abort_code) == (4, 0x2000, 0x06020000)
    r = f.decode_sdo_request(h("8040600000000405"))     # client abort, SDO timeout
    assert (r.cs, r.abort_code) == (4, 0x05040000)


@pytest.mark.parametrize("raw", ["", "40", "40416000000000", "404160000000000000"])
def test_sdo_wrong_length(raw: str) -> None:
    with pytest.raises(f.FrameError):
        f.decode_sdo_request(h(raw))
    with pytest.raises(f.FrameError):
        f.decode_sdo_response(h(raw))
