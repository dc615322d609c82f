"""CANopen (CiA 301) frame codecs: NMT, SYNC, EMCY, heartbeat / boot-up, SDO.

Pure functions on ``bytes``; decoders raise :class:`FrameError` for a frame that cannot
be what its COB-ID says (wrong length, reserved command), so that a receiver counts it
and drops it. Little-endian throughout, as CANopen is.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

# Function codes (the 4 high bits of the 11-bit COB-ID; node-ID in the low 7 bits).
COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY = 0x080        # + node-ID (1..127)
COB_TPDO = (0x180, 0x280, 0x380, 0x480)   # + node-ID
COB_RPDO = (0x200, 0x300, 0x400, 0x500)   # + node-ID
COB_SDO_TX = 0x580      # server -> client, + node-ID
COB_SDO_RX = 0x600      # client -> server, + node-ID
COB_HEARTBEAT = 0x700   # + node-ID


class FrameError(ValueError):
    """A frame that is malformed for its COB-ID (to be counted and dropped)."""


def check_node_id(node_id: int) -> int:
    if not 1 <= node_id <= 127:
        raise ValueError(f"node-ID {node_id} outside 1..127")
    return node_id


# --------------------------------------------------------------------------- NMT
class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


def encode_nmt(command: NmtCommand | int, node_id: int = 0) -> bytes:
    """NMT command, COB-ID 0x000; node 0 addresses every node."""
    if not 0 <= node_id <= 127:
        raise ValueError(f"NMT node-ID {node_id} outside 0..127")
    return bytes((int(NmtCommand(command)), node_id))


def decode_nmt(data: bytes) -> tuple[NmtCommand, int]:
    if len(data) != 2:
        raise FrameError(f"NMT frame of {len(data)} bytes, expected 2")
    try:
        cmd = NmtCommand(data[0])
    except ValueError:
        raise FrameError(f"unknown NMT command 0x{data[0]:02X}") from None
    if data[1] > 127:
        raise FrameError(f"NMT node-ID {data[1]} outside 0..127")
    return cmd, data[1]


# ------------------------------------------------------------ heartbeat / boot-up
class NmtState(IntEnum):
    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def encode_heartbeat(state: NmtState | int) -> bytes:
    """Heartbeat (and boot-up, state 0), COB-ID 0x700 + node-ID; toggle bit 7 stays 0."""
    return bytes((int(NmtState(state)),))


def decode_heartbeat(data: bytes) -> NmtState:
    if len(data) != 1:
        raise FrameError(f"heartbeat of {len(data)} bytes, expected 1")
    try:
        return NmtState(data[0] & 0x7F)
    except ValueError:
        raise FrameError(f"unknown NMT state 0x{data[0]:02X} in heartbeat") from None


# -------------------------------------------------------------------------- SYNC
def encode_sync(counter: int | None = None) -> bytes:
    """SYNC, COB-ID 0x080: empty, or one byte counter 1..240 (0x1019 > 1)."""
    if counter is None:
        return b""
    if not 1 <= counter <= 240:
        raise ValueError(f"SYNC counter {counter} outside 1..240")
    return bytes((counter,))


def decode_sync(data: bytes) -> int | None:
    if len(data) == 0:
        return None
    if len(data) != 1:
        raise FrameError(f"SYNC of {len(data)} bytes, expected 0 or 1")
    if not 1 <= data[0] <= 240:
        raise FrameError(f"SYNC counter {data[0]} outside 1..240")
    return data[0]


def next_sync_counter(counter: int, overflow: int) -> int:
    """The counter after ``counter`` with synchronous counter overflow value ``overflow``
    (2..240): counts 1, 2, ..., overflow, 1, ..."""
    return 1 if counter >= overflow else counter + 1


# -------------------------------------------------------------------------- EMCY
@dataclass(frozen=True)
class Emcy:
    error_code: int          # 0x0000 = error reset / no error
    error_register: int      # object 0x1001
    manufacturer: bytes = b"\0\0\0\0\0"   # 5 bytes

    def encode(self) -> bytes:
        if len(self.manufacturer) != 5:
            raise ValueError("EMCY manufacturer-specific field must be 5 bytes")
        return struct.pack("<HB", self.error_code, self.error_register) + self.manufacturer


def decode_emcy(data: bytes) -> Emcy:
    if len(data) != 8:
        raise FrameError(f"EMCY of {len(data)} bytes, expected 8")
    code, reg = struct.unpack_from("<HB", data)
    return Emcy(code, reg, bytes(data[3:8]))


# EMCY error codes used here (CiA 301 table 21, CiA 402).
EMCY_NO_ERROR = 0x0000
EMCY_GENERIC = 0x1000
EMCY_COMMUNICATION = 0x8100
EMCY_HEARTBEAT = 0x8130
EMCY_PDO_LENGTH = 0x8210
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_SYNC_LOSS = 0x8700      # "sync controller" error, as CiA 402 drives report it

# Error register 0x1001 bits.
ERR_REG_GENERIC = 0x01
ERR_REG_COMMUNICATION = 0x10


# --------------------------------------------------------------------------- SDO
class SdoAbort(IntEnum):
    TOGGLE = 0x05030000
    TIMEOUT = 0x05040000
    COMMAND = 0x05040001
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    NOT_MAPPABLE = 0x06040041
    PDO_LENGTH = 0x06040042
    PARAMETER_INCOMPATIBLE = 0x06040043
    LENGTH = 0x06070010
    LENGTH_HIGH = 0x06070012
    LENGTH_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    INVALID_VALUE = 0x06090030
    VALUE_HIGH = 0x06090031
    VALUE_LOW = 0x06090032
    GENERAL = 0x08000000
    DEVICE_STATE = 0x08000022


# Client command specifiers (byte 0, bits 7..5).
CCS_DOWNLOAD_SEGMENT = 0
CCS_INITIATE_DOWNLOAD = 1
CCS_INITIATE_UPLOAD = 2
CCS_UPLOAD_SEGMENT = 3
CS_ABORT = 4
# Server command specifiers.
SCS_UPLOAD_SEGMENT = 0
SCS_DOWNLOAD_SEGMENT = 1
SCS_INITIATE_UPLOAD = 2
SCS_INITIATE_DOWNLOAD = 3


def _mux(index: int, sub: int) -> bytes:
    return struct.pack("<HB", index, sub)


def sdo_initiate_download(index: int, sub: int, data: bytes) -> bytes:
    """Client request: expedited if 1..4 bytes, else initiate a segmented download with size."""
    if 1 <= len(data) <= 4:
        n = 4 - len(data)
        return bytes((0x23 | (n << 2),)) + _mux(index, sub) + bytes(data) + bytes(n)
    return bytes((0x21,)) + _mux(index, sub) + struct.pack("<I", len(data))


def sdo_download_segment(toggle: int, chunk: bytes, last: bool) -> bytes:
    if not 1 <= len(chunk) <= 7:
        raise ValueError("an SDO segment carries 1..7 bytes")
    n = 7 - len(chunk)
    return bytes(((toggle & 1) << 4 | n << 1 | int(last),)) + bytes(chunk) + bytes(n)


def sdo_initiate_upload(index: int, sub: int) -> bytes:
    return bytes((0x40,)) + _mux(index, sub) + bytes(4)


def sdo_upload_segment_request(toggle: int) -> bytes:
    return bytes((0x60 | (toggle & 1) << 4,)) + bytes(7)


def sdo_abort(index: int, sub: int, code: int) -> bytes:
    return bytes((0x80,)) + _mux(index, sub) + struct.pack("<I", int(code))


# Server responses.
def sdo_download_response(index: int, sub: int) -> bytes:
    return bytes((0x60,)) + _mux(index, sub) + bytes(4)


def sdo_download_segment_response(toggle: int) -> bytes:
    return bytes((0x20 | (toggle & 1) << 4,)) + bytes(7)


def sdo_upload_response(index: int, sub: int, data: bytes) -> bytes:
    """Expedited if 1..4 bytes, else initiate a segmented upload announcing the size."""
    if 1 <= len(data) <= 4:
        n = 4 - len(data)
        return bytes((0x43 | (n << 2),)) + _mux(index, sub) + bytes(data) + bytes(n)
    return bytes((0x41,)) + _mux(index, sub) + struct.pack("<I", len(data))


def sdo_upload_segment_response(toggle: int, chunk: bytes, last: bool) -> bytes:
    if not 1 <= len(chunk) <= 7:
        raise ValueError("an SDO segment carries 1..7 bytes")
    n = 7 - len(chunk)
    return bytes(((toggle & 1) << 4 | n << 1 | int(last),)) + bytes(chunk) + bytes(n)


@dataclass(frozen=True)
class SdoFrame:
    """A decoded SDO frame (either direction).

    ``cs`` is the command specifier (client or server, by direction); ``index``/``sub``
    are set for initiate and abort frames; ``data`` is the expedited value or segment
    payload; ``size`` the announced size of a segmented transfer (or None)."""

    cs: int
    index: int = 0
    sub: int = 0
    data: bytes = b""
    size: int | None = None
    toggle: int = 0
    last: bool = False
    expedited: bool = False
    abort_code: int = 0


def _decode_initiate(cmd: int, data: bytes, cs: int) -> SdoFrame:
    index, sub = struct.unpack_from("<HB", data, 1)
    e = bool(cmd & 0x02)
    s = bool(cmd & 0x01)
    if e:
        length = 4 - ((cmd >> 2) & 3) if s else 4
        return SdoFrame(cs, index, sub, bytes(data[4 : 4 + length]), length, expedited=True)
    size = struct.unpack_from("<I", data, 4)[0] if s else None
    return SdoFrame(cs, index, sub, b"", size)


def _decode_segment(cmd: int, data: bytes, cs: int) -> SdoFrame:
    n = (cmd >> 1) & 7
    return SdoFrame(cs, data=bytes(data[1 : 8 - n]), toggle=(cmd >> 4) & 1, last=bool(cmd & 1))


def decode_sdo_request(data: bytes) -> SdoFrame:
    """Decode a client -> server SDO frame (COB-ID 0x600 + node-ID)."""
    if len(data) != 8:
        raise FrameError(f"SDO request of {len(data)} bytes, expected 8")
    cmd = data[0]
    ccs = cmd >> 5
    if ccs == CCS_INITIATE_DOWNLOAD:
        return _decode_initiate(cmd, data, ccs)
    if ccs == CCS_DOWNLOAD_SEGMENT:
        return _decode_segment(cmd, data, ccs)
    if ccs in (CCS_INITIATE_UPLOAD,):
        index, sub = struct.unpack_from("<HB", data, 1)
        return SdoFrame(ccs, index, sub)
    if ccs == CCS_UPLOAD_SEGMENT:
        return SdoFrame(ccs, toggle=(cmd >> 4) & 1)
    if ccs == CS_ABORT:
        index, sub, code = struct.unpack_from("<HBI", data, 1)
        return SdoFrame(ccs, index, sub, abort_code=code)
    # 5, 6 (block transfer), 7 (reserved): the server answers with an abort.
    index, sub = struct.unpack_from("<HB", data, 1)
    return SdoFrame(ccs, index, sub)


def decode_sdo_response(data: bytes) -> SdoFrame:
    """Decode a server -> client SDO frame (COB-ID 0x580 + node-ID)."""
    if len(data) != 8:
        raise FrameError(f"SDO response of {len(data)} bytes, expected 8")
    cmd = data[0]
    scs = cmd >> 5
    if scs == SCS_INITIATE_UPLOAD:
        return _decode_initiate(cmd, data, scs)
    if scs == SCS_UPLOAD_SEGMENT:
        return _decode_segment(cmd, data, scs)
    if scs == SCS_INITIATE_DOWNLOAD:
        index, sub = struct.unpack_from("<HB", data, 1)
        return SdoFrame(scs, index, sub)
    if scs == SCS_DOWNLOAD_SEGMENT:
        return SdoFrame(scs, toggle=(cmd >> 4) & 1)
    if scs == CS_ABORT:
        index, sub, code = struct.unpack_from("<HBI", data, 1)
        return SdoFrame(scs, index, sub, abort_code=code)
    raise FrameError(f"unknown SDO server command 0x{cmd:02X}")
