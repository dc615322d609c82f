"""PDO mapping (CiA 301 7.4.7) and pre-compiled struct packing of PDO payloads.

A mapping entry is the UNSIGNED32 ``index << 16 | sub << 8 | bits``. Only byte-aligned
objects of 8, 16 or 32 bits are mapped here (every object the drive maps is).
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

from servo_rt.canopen.od import STRUCT_FORMAT, DataType, ObjectDictionary, bit_length

COB_ID_INVALID = 0x8000_0000   # COB-ID bit 31: PDO does not exist / not valid
COB_ID_NO_RTR = 0x4000_0000


def mapping_entry(index: int, sub: int, bits: int) -> int:
    return (index << 16) | (sub << 8) | bits


def split_entry(entry: int) -> tuple[int, int, int]:
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


@dataclass(frozen=True)
class PdoMapping:
    """The objects of one PDO, in frame order, with their data types."""

    entries: tuple[tuple[int, int, DataType], ...]

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(STRUCT_FORMAT[t] for _, _, t in self.entries))

    @property
    def size(self) -> int:
        return self.struct.size

    def encoded_entries(self) -> list[int]:
        return [mapping_entry(i, s, bit_length(t)) for i, s, t in self.entries]

    @classmethod
    def from_od(cls, od: ObjectDictionary, pairs: Sequence[tuple[int, int]]) -> PdoMapping:
        return cls(tuple((i, s, od.var(i, s).dtype) for i, s in pairs))


# The default PDO set of the simulated drive and of the master that talks to it.
def pdo_comm_index(kind: str, number: int) -> int:
    """Communication parameter object of RPDO/TPDO ``number`` (1-based)."""
    return (0x1400 if kind == "rpdo" else 0x1800) + number - 1


def pdo_map_index(kind: str, number: int) -> int:
    return (0x1600 if kind == "rpdo" else 0x1A00) + number - 1


def pdo_cob_id(kind: str, number: int, node_id: int) -> int:
    base = (0x200, 0x300, 0x400, 0x500) if kind == "rpdo" else (0x180, 0x280, 0x380, 0x480)
    return base[number - 1] + node_id
