"""The C codec for python-can's udp_multicast datagrams (csrc/udpmc.c) against python-can itself.

References: python-can's own ``pack_message`` (encode must give the same bytes) and its
receiver's ``unpack_message(data, replace={"timestamp": ...}, check=True)`` (decode must accept
what it accepts and give the same fields), with the ``msgpack`` package deciding what valid
msgpack is. Other valid encodings of the same map (other key orders, wider ints, float32,
str8/bin16/map16 headers, data as an array) come from a small msgpack writer in this file whose
output is checked with ``msgpack.unpackb``. No socket is opened."""
from __future__ import annotations

import ctypes
import math
import mmap
import struct
from collections.abc import Iterator
from typing import Any

import can
import msgpack  # type: ignore[import-untyped]
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message
from hypothesis import example, given, settings
from hypothesis import strategies as st

from servo_rt.core.ffi import ffi, lib

KEYS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
        "channel", "dlc", "data", "is_fd", "bitrate_switch", "error_state_indicator")
FLAGS = ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch",
         "error_state_indicator")
MAX = lib.SRT_UDPMC_MAX_DATAGRAM
PROT_NONE = 0                                   # <sys/mman.h>; not in the mmap module
I64 = st.integers(-(2**63), 2**64 - 1)          # every int msgpack can carry


# ---- the C functions ------------------------------------------------------------------------

def encode(can_id: int, extended: bool, data: bytes, ts: float) -> bytes:
    buf = ffi.new("uint8_t[]", MAX)
    n = lib.srt_udpmc_encode(can_id, int(extended), data, len(data), ts, buf, MAX)
    assert 0 < n <= MAX
    return bytes(ffi.buffer(buf, n))


def fields(f: Any) -> dict[str, Any]:
    return {"can_id": f.can_id, "extended": bool(f.extended), "remote": bool(f.remote),
            "error": bool(f.error), "fd": bool(f.fd), "brs": bool(f.brs), "esi": bool(f.esi),
            "dlc": f.dlc, "data": bytes(ffi.buffer(f.data, f.len)), "timestamp": f.timestamp}


def decode(b: bytes) -> dict[str, Any] | None:
    """The frame's fields, or None for SRT_E_ARG. The C side sees exactly len(b) bytes."""
    out = ffi.new("srt_udpmc_frame *")
    rc = lib.srt_udpmc_decode(ffi.from_buffer("uint8_t[]", b), len(b), out)
    assert rc in (lib.SRT_OK, lib.SRT_E_ARG)
    if rc != lib.SRT_OK:
        return None
    assert bytes(ffi.buffer(out.data))[out.len:] == bytes(64 - out.len)   # rest zeroed
    return fields(out)


# ---- the references -------------------------------------------------------------------------

def message_fields(m: can.Message, ts: Any) -> dict[str, Any]:
    return {"can_id": m.arbitration_id, "extended": bool(m.is_extended_id),
            "remote": bool(m.is_remote_frame), "error": bool(m.is_error_frame),
            "fd": bool(m.is_fd), "brs": bool(m.bitrate_switch),
            "esi": bool(m.error_state_indicator), "dlc": m.dlc, "data": bytes(m.data),
            "timestamp": float(ts) if isinstance(ts, (int, float)) else ts}


def reference(b: bytes) -> dict[str, Any] | None:
    """What python-can's udp_multicast receiver makes of datagram b (None: it refuses it), with
    the keys can.Message does not know dropped first (the C decoder skips those; python-can
    would refuse the datagram) and the timestamp as sent (the receiver replaces it)."""
    try:
        d = msgpack.unpackb(b, raw=False)
    except ValueError:              # msgpack's errors, UnicodeDecodeError
        return None
    if not isinstance(d, dict) or not all(isinstance(k, str) for k in d):
        return None
    known = {k: v for k, v in d.items() if k in KEYS}
    try:
        m = unpack_message(msgpack.packb(known, use_bin_type=True),
                           replace={"timestamp": 0.0}, check=True)
    except (ValueError, TypeError):  # Message._check; bytearray(); unknown keyword
        return None
    return message_fields(m, d.get("timestamp", 0.0))


def same(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    if a is None or b is None:
        return a is b
    ta, tb = a["timestamp"], b["timestamp"]
    ts_same = ta == tb or (math.isnan(ta) and math.isnan(tb))
    return ts_same and {**a, "timestamp": 0} == {**b, "timestamp": 0}


# ---- a msgpack writer that picks any valid width (checked against msgpack.unpackb) ------------

INT_FORMS = [(0xcc, ">B", 0, 2**8 - 1), (0xcd, ">H", 0, 2**16 - 1), (0xce, ">I", 0, 2**32 - 1),
             (0xcf, ">Q", 0, 2**64 - 1), (0xd0, ">b", -(2**7), 2**7 - 1),
             (0xd1, ">h", -(2**15), 2**15 - 1), (0xd2, ">i", -(2**31), 2**31 - 1),
             (0xd3, ">q", -(2**63), 2**63 - 1)]


def length_header(n: int, fix: int | None, fix_max: int, codes: tuple[int, ...],
                  pick: st.DataObject) -> bytes:
    forms = [bytes([fix | n])] if fix is not None and n <= fix_max else []
    for code, size in zip(codes, (1, 2, 4)[-len(codes):]):
        if n < 256 ** size:
            forms.append(bytes([code]) + n.to_bytes(size, "big"))
    return pick.draw(st.sampled_from(forms))


def wide(obj: Any, pick: st.DataObject) -> bytes:
    """Some valid msgpack encoding of obj (a list of pairs stands for a map, possibly with a
    key twice); str as str, bytes as bin, lists as arrays."""
    if obj is None:
        return b"\xc0"
    if obj is True or obj is False:
        return b"\xc3" if obj else b"\xc2"
    if isinstance(obj, int):
        forms = [bytes([obj])] if 0 <= obj <= 0x7f else []
        forms += [struct.pack(">b", obj)] if -32 <= obj < 0 else []
        forms += [bytes([c]) + struct.pack(f, obj) for c, f, lo, hi in INT_FORMS if lo <= obj <= hi]
        return pick.draw(st.sampled_from(forms))
    if isinstance(obj, float):
        forms = [b"\xcb" + struct.pack(">d", obj)]
        try:
            forms.append(b"\xca" + struct.pack(">f", obj))
        except OverflowError:
            pass
        return pick.draw(st.sampled_from(forms))
    if isinstance(obj, str):
        raw = obj.encode()
        return length_header(len(raw), 0xa0, 31, (0xd9, 0xda, 0xdb), pick) + raw
    if isinstance(obj, bytes):
        return length_header(len(obj), None, 0, (0xc4, 0xc5, 0xc6), pick) + obj
    if isinstance(obj, list) and all(isinstance(p, tuple) for p in obj) and obj:
        head = length_header(len(obj), 0x80, 15, (0xde, 0xdf), pick)
        return head + b"".join(wide(k, pick) + wide(v, pick) for k, v in obj)
    if isinstance(obj, list):
        head = length_header(len(obj), 0x90, 15, (0xdc, 0xdd), pick)
        return head + b"".join(wide(e, pick) for e in obj)
    raise TypeError(obj)


def alike(a: Any, b: Any) -> bool:
    """Equal, but a float may have been written as float32 (and NaN is NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return (a == b or (math.isnan(a) and math.isnan(b))
                or struct.unpack(">f", struct.pack(">f", a))[0] == b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(alike(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def wide_map(pairs: list[tuple[str, Any]], pick: st.DataObject) -> bytes:
    if not pairs:
        return pick.draw(st.sampled_from([b"\x80", b"\xde\x00\x00", b"\xdf\x00\x00\x00\x00"]))
    b = wide(pairs, pick)
    got = msgpack.unpackb(b, raw=False)                   # the writer writes valid msgpack
    want = dict(pairs)                                    # of this map
    assert list(got) == list(want) and all(alike(want[k], got[k]) for k in want)
    return b


# ---- strategies -----------------------------------------------------------------------------

ids_std = st.integers(0, 0x7ff)
ids_ext = st.integers(0, 0x1fff_ffff)
timestamps = st.floats(allow_nan=False, allow_infinity=True)
channels = st.one_of(st.none(), st.text(max_size=40), I64)


@st.composite
def messages(draw: st.DrawFn) -> can.Message:
    """A can.Message that python-can's receiver accepts: data, remote, error and FD frames."""
    ext = draw(st.booleans())
    kind = draw(st.sampled_from(["data", "remote", "error", "fd"]))
    kw: dict[str, Any] = {"is_extended_id": ext,
                          "arbitration_id": draw(ids_ext if ext else ids_std),
                          "channel": draw(channels)}
    if kind == "remote":
        kw.update(is_remote_frame=True, dlc=draw(st.integers(0, 8)))
    elif kind == "fd":
        kw.update(is_fd=True, data=draw(st.binary(max_size=64)),
                  bitrate_switch=draw(st.booleans()), error_state_indicator=draw(st.booleans()))
    else:
        kw.update(is_error_frame=kind == "error", data=draw(st.binary(max_size=8)))
    msg = can.Message(check=True, **kw)
    msg.timestamp = draw(timestamps)    # any: _check refuses < 0, the receiver replaces it
    return msg


scalars = st.one_of(st.none(), st.booleans(), I64, st.floats(), st.text(max_size=40),
                    st.binary(max_size=40))


@st.composite
def maps(draw: st.DrawFn) -> list[tuple[str, Any]]:
    """Key/value pairs for a datagram, drawn from the value types for which the C decoder
    mirrors python-can's receiver exactly (and some it accepts as extras: unknown keys with
    scalar values). Often invalid: dlc vs data, id ranges, flag combinations."""
    data = draw(st.one_of(st.none(), st.binary(max_size=70),
                          st.lists(st.integers(0, 255), max_size=70),
                          st.lists(st.one_of(st.integers(-2, 300), st.floats(), st.text()),
                                   max_size=10),
                          st.floats(), st.text(max_size=10)))    # (a remote frame's is dropped)
    size = len(data) if isinstance(data, (bytes, list)) else 0
    flag = st.one_of(st.booleans(), st.sampled_from([0, 1]))
    strategies: dict[str, st.SearchStrategy[Any]] = {
        "timestamp": st.one_of(st.floats(), I64),
        "arbitration_id": st.one_of(ids_std, ids_ext, st.integers(0x7fe, 0x801),
                                    st.integers(0x1fff_fffe, 0x2000_0001), I64, st.none()),
        "channel": scalars,
        "dlc": st.one_of(st.just(size), st.none(), st.integers(-2, 70), I64),
        "data": st.just(data),
        **{k: flag for k in FLAGS},
    }
    keys = draw(st.lists(st.sampled_from(KEYS), unique=True, min_size=0, max_size=11)
                if draw(st.booleans()) else st.permutations(KEYS))
    pairs = [(k, draw(strategies[k])) for k in keys]
    extra = draw(st.lists(st.tuples(st.text(max_size=20).filter(lambda k: k not in KEYS),
                                    scalars), max_size=3))
    for kv in extra:
        pairs.insert(draw(st.integers(0, len(pairs))), kv)
    if pairs and draw(st.integers(0, 4)) == 0:              # a key twice: the last one counts
        k = draw(st.sampled_from([k for k, _ in pairs]))
        again = (st.one_of(st.none(), st.binary(max_size=9)) if k == "data"
                 else strategies.get(k, scalars))
        pairs.insert(draw(st.integers(0, len(pairs))), (k, draw(again)))
    return pairs


# ---- encode ---------------------------------------------------------------------------------

@settings(max_examples=300)
@given(ext=st.booleans(), data=st.data(), payload=st.binary(max_size=8), ts=timestamps)
@example(ext=False, data=None, payload=b"", ts=0.0)
@example(ext=True, data=None, payload=bytes(range(8)), ts=-0.0)
@example(ext=True, data=None, payload=b"\xff" * 8, ts=float("nan"))
@example(ext=False, data=None, payload=b"\x01", ts=-1.5e300)
@example(ext=True, data=None, payload=b"\x01\x02", ts=1.7e9)
def test_encode_is_byte_identical_to_pack_message(ext: bool, data: st.DataObject | None,
                                                  payload: bytes, ts: float) -> None:
    edges = [0, 0x7f, 0x80, 0xff, 0x100, 0x7ff] + ([0xffff, 0x10000, 0x1fff_ffff] if ext else [])
    can_ids = edges if data is None else [data.draw(ids_ext if ext else ids_std)]
    for can_id in can_ids:
        msg = can.Message(timestamp=ts, arbitration_id=can_id, is_extended_id=ext,
                          dlc=len(payload), data=payload)
        assert encode(can_id, ext, payload, ts) == pack_message(msg)


def test_encode_fits_max_datagram_and_checks_the_buffer() -> None:
    worst = encode(0x1fff_ffff, True, bytes(8), 1.0)
    assert len(worst) == 164 <= MAX
    assert len(encode(0x7ff, False, bytes(8), 1.0)) == 162      # an 11-bit COB-ID >= 0x100
    # exactly the size fits; one byte less is refused and nothing is written
    n = len(worst)
    buf = ffi.new("uint8_t[]", n)
    assert lib.srt_udpmc_encode(0x1fff_ffff, 1, bytes(8), 8, 1.0, buf, n) == n
    buf = ffi.new("uint8_t[]", [0xa5] * n)
    assert lib.srt_udpmc_encode(0x1fff_ffff, 1, bytes(8), 8, 1.0, buf, n - 1) == lib.SRT_E_ARG
    assert bytes(ffi.buffer(buf)) == b"\xa5" * n
    assert lib.srt_udpmc_encode(1, 0, bytes(8), 8, 1.0, buf, 0) == lib.SRT_E_ARG


@pytest.mark.parametrize("can_id,ext,length", [(0x800, 0, 0), (0xffff_ffff, 0, 0),
                                               (0x2000_0000, 1, 0), (0xffff_ffff, 1, 0),
                                               (1, 0, 9), (1, 1, 64), (1, 0, 0xffff_ffff)])
def test_encode_refuses_bad_arguments(can_id: int, ext: int, length: int) -> None:
    buf = ffi.new("uint8_t[]", 4096)
    data = ffi.new("uint8_t[]", 64)
    assert lib.srt_udpmc_encode(can_id, ext, data, length, 0.0, buf, 4096) == lib.SRT_E_ARG


def test_encode_null_pointers() -> None:
    buf = ffi.new("uint8_t[]", MAX)
    assert lib.srt_udpmc_encode(1, 0, ffi.NULL, 1, 0.0, buf, MAX) == lib.SRT_E_ARG
    assert lib.srt_udpmc_encode(1, 0, b"x", 1, 0.0, ffi.NULL, MAX) == lib.SRT_E_ARG
    n = lib.srt_udpmc_encode(0x123, 0, ffi.NULL, 0, 2.0, buf, MAX)       # no data, no pointer
    assert bytes(ffi.buffer(buf, n)) == pack_message(can.Message(timestamp=2.0,
                                                                 arbitration_id=0x123,
                                                                 is_extended_id=False))


# ---- decode ---------------------------------------------------------------------------------

@settings(max_examples=300)
@given(msg=messages())
def test_decode_of_pack_message_gives_the_message_back(msg: can.Message) -> None:
    b = pack_message(msg)
    unpack_message(b, replace={"timestamp": 0.0}, check=True)          # python-can takes it
    assert decode(b) == message_fields(msg, msg.timestamp)


@given(can_id=ids_std, payload=st.binary(max_size=8), ts=timestamps)
def test_decode_inverts_encode(can_id: int, payload: bytes, ts: float) -> None:
    got = decode(encode(can_id, False, payload, ts))
    assert got == {"can_id": can_id, "extended": False, "remote": False, "error": False,
                   "fd": False, "brs": False, "esi": False, "dlc": len(payload),
                   "data": payload, "timestamp": ts}


@settings(max_examples=200)
@given(msg=messages(), data=st.data())
def test_decode_accepts_other_key_orders_and_encodings(msg: can.Message,
                                                       data: st.DataObject) -> None:
    d = msgpack.unpackb(pack_message(msg), raw=False)
    order = data.draw(st.permutations(list(d)))
    shuffled = msgpack.packb({k: d[k] for k in order}, use_bin_type=True)
    assert decode(shuffled) == message_fields(msg, msg.timestamp)
    # any width of every value, data as bin or as an array of ints, extra scalar keys
    pairs: list[tuple[str, Any]] = [(k, bytes(d[k]) if k == "data" else d[k]) for k in order]
    if data.draw(st.booleans()):
        pairs = [(k, list(v) if k == "data" else v) for k, v in pairs]
    for kv in data.draw(st.lists(st.tuples(st.sampled_from(["is_rx", "x", "kind", "é"]),
                                           scalars), max_size=3)):
        pairs.insert(data.draw(st.integers(0, len(pairs))), kv)
    b = wide_map(pairs, data)
    want = message_fields(msg, msgpack.unpackb(b, raw=False)["timestamp"])   # float32 rounds
    assert same(decode(b), want)


def test_decode_hand_made_datagram() -> None:
    """Keys out of order with str8 keys, a map16 header, int64/uint16 ints, float32 time,
    data as bin16 and as an array, an int channel and two unknown keys."""
    b = (b"\xde\x00\x0a"
         + b"\xd9\x04data" + b"\xc5\x00\x03\x01\x02\x03"
         + b"\xa3dlc" + b"\xd3" + (3).to_bytes(8, "big")
         + b"\xaearbitration_id" + b"\xcd\x01\x23"
         + b"\xaeis_extended_id" + b"\x00"              # the int 0 as a flag
         + b"\xa7channel" + b"\xd0\xfe"
         + b"\xa9timestamp" + b"\xca" + struct.pack(">f", 2.5)
         + b"\xa5is_rx" + b"\xc3"
         + b"\xa1?" + b"\xdb\x00\x00\x00\x02hi"
         + b"\xa5is_fd" + b"\xc2"
         + b"\xa4data" + b"\x93\x07\xcc\x08\xd0\x09")    # data again, as an array: it counts
    got = decode(b)
    assert got == {"can_id": 0x123, "extended": False, "remote": False, "error": False,
                   "fd": False, "brs": False, "esi": False, "dlc": 3, "data": b"\x07\x08\x09",
                   "timestamp": 2.5}
    assert msgpack.unpackb(b, raw=False)["data"] == [7, 8, 9]


def test_decode_repeated_keys_last_one_counts() -> None:
    """msgpack-python builds a dict: a refused value followed by a good one is fine."""
    for first, last in ((b"\xff", b"\x00"), (b"\xcb" + struct.pack(">d", 1.5), b"\xc0"),
                        (b"\x00", b"\x05")):
        b = b"\x82\xa3dlc" + first + b"\xa3dlc" + last
        want = reference(b)
        assert want is None if last == b"\x05" else want is not None
        assert same(decode(b), want)
    bad_last = b"\x82\xa3dlc\x00\xa3dlc\xff"
    assert reference(bad_last) is None and decode(bad_last) is None


def test_decode_defaults_of_missing_keys() -> None:
    # can.Message(): extended id, timestamp 0, dlc = len(data)
    assert decode(b"\x80") == message_fields(can.Message(), 0.0)
    assert decode(msgpack.packb({"data": b"ab"})) == message_fields(can.Message(data=b"ab"), 0)
    # a remote frame's data is dropped, its dlc kept
    rtr = msgpack.packb({"is_remote_frame": True, "dlc": 4, "data": bytes(100)})
    assert reference(rtr) is not None
    assert decode(rtr) == message_fields(can.Message(is_remote_frame=True, dlc=4), 0)


@pytest.mark.parametrize("d", [
    {"is_remote_frame": True, "is_error_frame": True},
    {"is_remote_frame": True, "is_fd": True},
    {"arbitration_id": 0x800, "is_extended_id": False},
    {"arbitration_id": 0x2000_0000},
    {"arbitration_id": -1},
    {"arbitration_id": None},
    {"dlc": 9, "data": bytes(9)},
    {"dlc": 65, "data": bytes(65), "is_fd": True},
    {"dlc": 2, "data": b"a"},
    {"dlc": -1},
    {"bitrate_switch": True},
    {"error_state_indicator": True},
    {"data": [256]},
    {"data": [-1]},
])
def test_decode_refuses_what_python_can_refuses(d: dict[str, Any]) -> None:
    b = msgpack.packb(d, use_bin_type=True)
    assert reference(b) is None
    assert decode(b) is None


@pytest.mark.parametrize("b", [
    b"\x81\xa7channel\xa2\xc3\x28",             # invalid UTF-8 in a str value
    b"\x81\xa3\xed\xa0\x80\xc0",                # a surrogate (U+D800) in a key
    b"\x81\xa4\xf4\x90\x80\x80\xc0",            # above U+10FFFF
    b"\x81\xa3\xe0\x9f\xbf\xc0",                # an overlong 3-byte form
    b"\x81\xa2\xc3\xc0",                        # a continuation byte missing
    b"\x81\xa1\xc3\xa0",                        # ... cut by the str's end (next: a fixstr)
    b"\x81\xa7channel\xa1\xc3",                 # ... at the datagram's end
    b"\x82\xa7channel\x92\xa3dlc\x00",           # an array's elements are not map entries
    b"\x81\xa2\xc0\x80\xc0",                    # an overlong form in a key
    b"\x81\x01\xc0",                            # a non-str key
    b"\x81\xc4\x03dlc\x00",                     # a bin key
    b"\x81\xa3dlc\xc1",                         # the never-used byte
    b"\x80\xc0",                                # trailing bytes
    b"\x90",                                    # not a map
    b"",
])
def test_decode_refuses_invalid_msgpack(b: bytes) -> None:
    assert reference(b) is None
    assert decode(b) is None


@pytest.mark.parametrize("value", [msgpack.ExtType(1, b"x"), [1], [], {"a": 1}, {}])
def test_decode_refuses_containers_and_ext_in_skipped_values(value: Any) -> None:
    """Documented limits: python-can would take these as a channel; the C side does not."""
    for key in ("channel", "unknown"):
        assert decode(msgpack.packb({key: value})) is None


@pytest.mark.parametrize("d", [{"is_fd": 2}, {"is_extended_id": -1}, {"is_remote_frame": 0.0},
                               {"arbitration_id": 5.0}, {"dlc": 1.0, "data": b"x"},
                               {"data": 2, "dlc": 2}, {"timestamp": None}, {"timestamp": "1"}])
def test_decode_refuses_other_types_python_can_takes(d: dict[str, Any]) -> None:
    """Documented limits: python-can takes any truthy flag, float ids and dlcs, an int n as n
    zero data bytes and any timestamp (it replaces it); the C side takes bools or 0/1 as
    flags, ints as ids and dlcs, bytes as data, numbers as timestamps."""
    b = msgpack.packb(d, use_bin_type=True)
    assert reference(b) is not None
    assert decode(b) is None


@settings(max_examples=400)
@given(pairs=maps(), pick=st.data())
def test_decode_agrees_with_python_can_receiver(pairs: list[tuple[str, Any]],
                                                pick: st.DataObject) -> None:
    b = wide_map(pairs, pick)
    assert same(decode(b), reference(b))


@settings(max_examples=100)
@given(msg=messages())
def test_decode_refuses_every_truncation(msg: can.Message) -> None:
    b = pack_message(msg)
    for k in range(len(b)):
        assert decode(b[:k]) is None, k
        with pytest.raises(ValueError):
            msgpack.unpackb(b[:k])
    assert decode(b + b"\x00") is None


def test_decode_null_pointers_and_no_write_on_error() -> None:
    out = ffi.new("srt_udpmc_frame *")
    b = pack_message(can.Message(arbitration_id=5, data=b"abc"))
    assert lib.srt_udpmc_decode(ffi.NULL, 0, out) == lib.SRT_E_ARG
    assert lib.srt_udpmc_decode(b, len(b), ffi.NULL) == lib.SRT_E_ARG
    ffi.memmove(out, b"\x5a" * ffi.sizeof(out[0]), ffi.sizeof(out[0]))
    before = bytes(ffi.buffer(out))
    for bad in (b[:-1], b + b"\x00", msgpack.packb({"dlc": 9})):
        assert lib.srt_udpmc_decode(bad, len(bad), out) == lib.SRT_E_ARG
        assert bytes(ffi.buffer(out)) == before


@settings(max_examples=400)
@given(b=st.binary(max_size=300))
@example(b=b"\xdf\xff\xff\xff\xff")
@example(b=b"\x81\xa4data\xdd\xff\xff\xff\xff")
@example(b=b"\x81\xa4data\xc6\xff\xff\xff\xff")
def test_decode_garbage(b: bytes) -> None:
    got = decode(b)
    if got is not None:
        assert same(got, reference(b))


@settings(max_examples=300)
@given(msg=messages(), edits=st.lists(st.tuples(st.integers(0, 300), st.integers(0, 255),
                                                st.sampled_from(["set", "insert", "delete"])),
                                      min_size=1, max_size=4))
def test_decode_mutated_datagrams(msg: can.Message, edits: list[tuple[int, int, str]]) -> None:
    b = bytearray(pack_message(msg))
    for pos, byte, op in edits:
        pos %= len(b) + 1
        if op == "insert":
            b.insert(pos, byte)
        elif pos < len(b):
            if op == "set":
                b[pos] = byte
            else:
                del b[pos]
    got = decode(bytes(b))
    if got is not None:
        assert same(got, reference(bytes(b)))


# ---- never reads past n: the datagram ends where an inaccessible page begins ------------------

class GuardedPage:
    """One read/write page followed by a PROT_NONE page (a read past the end faults)."""

    def __init__(self) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.mmap.restype = ctypes.c_void_p
        libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int,
                              ctypes.c_int, ctypes.c_long]
        libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        libc.munmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        self.libc, self.page = libc, mmap.PAGESIZE
        addr = libc.mmap(None, 2 * self.page, mmap.PROT_READ | mmap.PROT_WRITE,
                         mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS, -1, 0)
        assert addr not in (None, ctypes.c_void_p(-1).value), ctypes.get_errno()
        self.addr = addr
        assert libc.mprotect(addr + self.page, self.page, PROT_NONE) == 0

    def decode(self, b: bytes) -> int:
        assert len(b) <= self.page
        start = self.addr + self.page - len(b)
        ctypes.memmove(start, b, len(b))
        out = ffi.new("srt_udpmc_frame *")
        return lib.srt_udpmc_decode(ffi.cast("const uint8_t *", start), len(b), out)

    def close(self) -> None:
        self.libc.munmap(self.addr, 2 * self.page)


@pytest.fixture(scope="module")
def guarded() -> Iterator[GuardedPage]:
    g = GuardedPage()
    yield g
    g.close()


@settings(max_examples=60)
@given(msg=messages(), garbage=st.binary(max_size=200))
def test_decode_never_reads_past_n(guarded: GuardedPage, msg: can.Message,
                                   garbage: bytes) -> None:
    b = pack_message(msg)
    assert guarded.decode(b) == lib.SRT_OK
    for k in range(len(b)):
        assert guarded.decode(b[:k]) == lib.SRT_E_ARG
    guarded.decode(garbage)
    # headers that promise more than there is, cut at every byte
    for head in (b"\xdf\xff\xff\xff\xff", b"\x81\xa4data\xc6\x00\x00\x01\x00",
                 b"\x81\xa4data\xdd\x00\x00\x00\x40", b"\x81\xa9timestamp\xcb\x00\x00",
                 b"\x81\xdb\x00\x00\x00\x10chan", b"\x81\xa3dlc\xd3\x00",
                 b"\x81\xa7channel\xa2\xf0\x9f"):
        for k in range(len(head) + 1):
            assert guarded.decode(head[:k]) == lib.SRT_E_ARG
