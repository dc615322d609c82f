"""Bad frames: decoders raise only FrameError, the SDO server always answers with a frame of
8 bytes or drops, the drive and the master's dispatch never raise, whatever arrives."""
from __future__ import annotations

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.canopen import frames as f
from servo_rt.canopen.consumers import EmcyConsumer, HeartbeatConsumer
from servo_rt.cia402.statemachine import State
from servo_rt.drive import DriveConfig, RigidInertia, SimulatedDrive

payload = st.binary(min_size=0, max_size=8)
DECODERS = [f.decode_nmt, f.decode_sync, f.decode_heartbeat, f.decode_emcy,
            f.decode_sdo_request, f.decode_sdo_response]


@given(st.sampled_from(DECODERS), payload)
def test_decoders_raise_only_frame_error(decode, data: bytes) -> None:  # type: ignore[no-untyped-def]
    try:
        decode(data)
    except f.FrameError:
        pass


@given(st.lists(st.binary(min_size=0, max_size=9), max_size=30))
def test_sdo_server_survives_any_request_sequence(reqs: list[bytes]) -> None:
    d = SimulatedDrive(1, DriveConfig(), RigidInertia())
    d.boot(0.0)
    for req in reqs:
        out = d.handle(0x601, req, 0.0)
        for cob, data in out:
            assert len(data) == 8 if cob == 0x581 else True
        if len(req) != 8:
            assert not [c for c, _ in out if c == 0x581]     # dropped, not answered


sdo_cmd = st.sampled_from([0x20, 0x21, 0x23, 0x27, 0x2B, 0x2F, 0x40, 0x60, 0x70, 0x00, 0x10,
                           0x80, 0xA0, 0xC0])
index = st.sampled_from([0x1000, 0x1006, 0x1017, 0x1018, 0x1400, 0x1600, 0x1800, 0x1A00,
                         0x1A02, 0x2010, 0x2012, 0x6040, 0x6060, 0x6071, 0x6072, 0x607A,
                         0x2FFF, 0x9999])


@given(st.lists(st.tuples(sdo_cmd, index, st.integers(0, 9), st.binary(min_size=4, max_size=4)),
                max_size=40))
@settings(max_examples=300)
def test_structured_sdo_fuzz_keeps_the_dictionary_typed(reqs) -> None:  # type: ignore[no-untyped-def]
    d = SimulatedDrive(1, DriveConfig(), RigidInertia())
    d.boot(0.0)
    for cmd, idx, sub, data in reqs:
        d.handle(0x601, bytes((cmd,)) + struct.pack("<HB", idx, sub) + data, 0.0)
    for obj in d.od:
        for v in obj.subs.values():
            v.encode()                      # every value still fits its type
    assert d.od.get(0x6061) in (8, 10)


frame = st.tuples(st.sampled_from([0x000, 0x080, 0x081, 0x181, 0x201, 0x301, 0x401, 0x581,
                                   0x601, 0x602, 0x701, 0x7FF, 0x123]), payload)


@given(st.lists(frame, max_size=60), st.booleans())
@settings(max_examples=300)
def test_drive_survives_any_frames(frames, started: bool) -> None:  # type: ignore[no-untyped-def]
    d = SimulatedDrive(1, DriveConfig(), RigidInertia())
    d.boot(0.0)
    if started:
        d.handle(0x000, b"\x01\x01", 0.0)
        for cw in (0x06, 0x07, 0x0F):
            d.handle(0x601, f.sdo_initiate_download(0x6040, 0, struct.pack("<H", cw)), 0.0)
    now = 0.0
    for cob, data in frames:
        now += 0.0005
        for c, out in d.handle(cob, data, now) + d.poll(now):
            assert 0 <= c <= 0x7FF and len(out) <= 8
    assert isinstance(d.state, State)


@given(st.lists(st.tuples(st.integers(0, 0x7FF), payload), max_size=50))
def test_master_consumers_survive_any_frames(frames) -> None:  # type: ignore[no-untyped-def]
    hb, em = HeartbeatConsumer(), EmcyConsumer()
    for cob, data in frames:
        if cob & 0x780 == 0x700:
            hb.on_frame(cob & 0x7F, data, 0.0)
        elif cob & 0x780 == 0x080:
            em.on_frame(cob & 0x7F, data, 0.0)
    assert hb.dropped + em.dropped + len(em.history) + sum(n.bootups for n in hb.nodes.values()) >= 0
