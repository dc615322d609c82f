"""A small object dictionary: typed variables with access rights, limits and write hooks.

It backs the simulated drive's SDO server and PDOs, and writes the EDS that ships with the
package, so the EDS and the device cannot disagree.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import IntEnum

from servo_rt.canopen.frames import SdoAbort


class DataType(IntEnum):
    BOOLEAN = 0x0001
    INTEGER8 = 0x0002
    INTEGER16 = 0x0003
    INTEGER32 = 0x0004
    UNSIGNED8 = 0x0005
    UNSIGNED16 = 0x0006
    UNSIGNED32 = 0x0007
    REAL32 = 0x0008
    VISIBLE_STRING = 0x0009


STRUCT_FORMAT = {
    DataType.BOOLEAN: "?",
    DataType.INTEGER8: "b",
    DataType.INTEGER16: "h",
    DataType.INTEGER32: "i",
    DataType.UNSIGNED8: "B",
    DataType.UNSIGNED16: "H",
    DataType.UNSIGNED32: "I",
    DataType.REAL32: "f",
}

INT_RANGE = {
    DataType.BOOLEAN: (0, 1),
    DataType.INTEGER8: (-(2**7), 2**7 - 1),
    DataType.INTEGER16: (-(2**15), 2**15 - 1),
    DataType.INTEGER32: (-(2**31), 2**31 - 1),
    DataType.UNSIGNED8: (0, 2**8 - 1),
    DataType.UNSIGNED16: (0, 2**16 - 1),
    DataType.UNSIGNED32: (0, 2**32 - 1),
}


def bit_length(dtype: DataType) -> int:
    return 8 * struct.calcsize("<" + STRUCT_FORMAT[dtype])


class SdoAbortError(Exception):
    """Raised by dictionary access; the SDO server turns it into an abort frame."""

    def __init__(self, code: SdoAbort | int, why: str = "") -> None:
        self.code = int(code)
        super().__init__(f"SDO abort 0x{self.code:08X} {why}".strip())


Value = int | float | str
WriteHook = Callable[["Variable", Value], None]   # may raise SdoAbortError to refuse


@dataclass
class Variable:
    index: int
    sub: int
    name: str
    dtype: DataType
    access: str = "rw"            # "ro", "rw", "wo", "const"
    default: Value = 0
    low: float | None = None
    high: float | None = None
    pdo_mappable: bool = False
    unit: str = ""                # documentation: "counts", "per mille", "rad (link side)"...
    eds_default: str = ""         # default as the EDS writes it, e.g. "$NODEID+0x180"
    value: Value = field(init=False)
    hook: WriteHook | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.value = self.default

    # --- encoding
    def encode(self, value: Value | None = None) -> bytes:
        v = self.value if value is None else value
        if self.dtype == DataType.VISIBLE_STRING:
            return str(v).encode("ascii")
        return struct.pack("<" + STRUCT_FORMAT[self.dtype], v)

    def decode(self, data: bytes) -> Value:
        """Decode a value written by SDO; checks the length, the type's and the object's range."""
        if self.dtype == DataType.VISIBLE_STRING:
            try:
                return bytes(data).decode("ascii")
            except UnicodeDecodeError:
                raise SdoAbortError(SdoAbort.INVALID_VALUE, "not ASCII") from None
        size = struct.calcsize("<" + STRUCT_FORMAT[self.dtype])
        if len(data) > size:
            raise SdoAbortError(SdoAbort.LENGTH_HIGH, f"{len(data)} bytes for {self.name}")
        if len(data) < size:
            raise SdoAbortError(SdoAbort.LENGTH_LOW, f"{len(data)} bytes for {self.name}")
        (v,) = struct.unpack("<" + STRUCT_FORMAT[self.dtype], data)
        if self.dtype == DataType.REAL32 and not math.isfinite(v):
            raise SdoAbortError(SdoAbort.INVALID_VALUE, f"{v} for {self.name}")
        if self.dtype == DataType.BOOLEAN:
            v = int(v)
        self.check_range(v)
        return v

    def check_range(self, v: Value) -> None:
        if self.low is not None and v < self.low:  # type: ignore[operator]
            raise SdoAbortError(SdoAbort.VALUE_LOW, f"{v} < {self.low} for {self.name}")
        if self.high is not None and v > self.high:  # type: ignore[operator]
            raise SdoAbortError(SdoAbort.VALUE_HIGH, f"{v} > {self.high} for {self.name}")

    @property
    def readable(self) -> bool:
        return self.access != "wo"

    @property
    def writable(self) -> bool:
        return self.access in ("rw", "wo")


@dataclass
class OdObject:
    index: int
    name: str
    kind: str                       # "VAR", "ARRAY", "RECORD"
    subs: dict[int, Variable] = field(default_factory=dict)


class ObjectDictionary:
    def __init__(self) -> None:
        self.objects: dict[int, OdObject] = {}

    # --- building
    def add_var(self, var: Variable) -> Variable:
        self.objects[var.index] = OdObject(var.index, var.name, "VAR", {0: var})
        return var

    def add_record(self, index: int, name: str, subs: list[Variable], kind: str = "RECORD",
                   sub0_access: str = "const") -> OdObject:
        top = max(v.sub for v in subs)
        sub0 = Variable(index, 0, "Highest sub-index supported", DataType.UNSIGNED8,
                        sub0_access, top, 0, top)
        obj = OdObject(index, name, kind, {0: sub0})
        for v in subs:
            obj.subs[v.sub] = v
        self.objects[index] = obj
        return obj

    def __iter__(self) -> Iterator[OdObject]:
        return iter(sorted(self.objects.values(), key=lambda o: o.index))

    def __contains__(self, key: tuple[int, int]) -> bool:
        obj = self.objects.get(key[0])
        return obj is not None and key[1] in obj.subs

    def var(self, index: int, sub: int = 0) -> Variable:
        obj = self.objects.get(index)
        if obj is None:
            raise SdoAbortError(SdoAbort.NO_OBJECT, f"0x{index:04X}")
        v = obj.subs.get(sub)
        if v is None:
            raise SdoAbortError(SdoAbort.NO_SUBINDEX, f"0x{index:04X}:{sub}")
        return v

    # --- internal access (the device itself; no access rights)
    def get(self, index: int, sub: int = 0) -> Value:
        return self.var(index, sub).value

    def set(self, index: int, sub: int, value: Value) -> None:
        self.var(index, sub).value = value

    def reset(self, low: int = 0x0000, high: int = 0xFFFF) -> None:
        """Back to defaults for the objects in [low, high] (reset node / reset communication)."""
        for obj in self.objects.values():
            if low <= obj.index <= high:
                for v in obj.subs.values():
                    v.value = v.default

    # --- SDO access
    def sdo_read(self, index: int, sub: int) -> bytes:
        v = self.var(index, sub)
        if not v.readable:
            raise SdoAbortError(SdoAbort.WRITE_ONLY, v.name)
        return v.encode()

    def sdo_write(self, index: int, sub: int, data: bytes) -> None:
        v = self.var(index, sub)
        if not v.writable:
            raise SdoAbortError(SdoAbort.READ_ONLY, v.name)
        value = v.decode(data)
        if v.hook is not None:
            v.hook(v, value)      # may refuse; the hook may also set the value itself
        v.value = value
