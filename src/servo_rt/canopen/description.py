"""A drive as its EDS/DCF describes it (CiA 306), read with the ``canopen`` library's parser.

What the configuration, the master and ``servo-rt drive inspect`` ask of a device file:
whether an object exists, its name, data type, access type and PDO mappability, how many
PDOs the device has, which modes 0x6502 announces. Objects are named ``0x6071``,
``0x60C1:1`` or by their EDS name (``"Target torque"``).
"""
from __future__ import annotations

import configparser
import re
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from servo_rt.canopen.od import DataType
from servo_rt.errors import InputError

BUNDLED_EDS = str(files("servo_rt.data") / "servo_rt_drive.eds")

#: 0x6502 bit -> mode of operation name (CiA 402)
MODE_BITS = {0: "pp", 1: "vl", 2: "pv", 3: "tq", 5: "hm", 6: "ip", 7: "csp", 8: "csv", 9: "cst"}

_ACCESS_READ = ("ro", "rw", "rww", "rwr", "const")
_ACCESS_WRITE = ("wo", "rw", "rww", "rwr")


@dataclass(frozen=True)
class ObjectInfo:
    """One variable of the dictionary (a VAR or one sub-index of an ARRAY/RECORD)."""

    index: int
    sub: int
    name: str
    dtype: DataType | None       # None: a type servo-rt does not handle (domain, 64 bit, ...)
    bits: int                    # 0 when unknown
    access: str
    pdo_mappable: bool
    default: object
    low: float | None = None     # LowLimit / HighLimit of the EDS, if given
    high: float | None = None

    @property
    def label(self) -> str:
        """``0x6071:0 Target torque``: how every message names an object."""
        return f"0x{self.index:04X}:{self.sub} {self.name}"

    @property
    def readable(self) -> bool:
        return self.access in _ACCESS_READ

    @property
    def writable(self) -> bool:
        return self.access in _ACCESS_WRITE


_REF = re.compile(r"^\s*(0x[0-9a-fA-F]{1,4}|\d+)\s*(?::\s*(0x[0-9a-fA-F]{1,2}|\d+))?\s*$")


def parse_ref(text: str) -> tuple[int, int | None] | None:
    """``"0x6071"`` -> (0x6071, None), ``"0x60C1:1"`` -> (0x60C1, 1); None for a name."""
    m = _REF.match(text)
    if not m:
        return None
    return int(m.group(1), 0), (int(m.group(2), 0) if m.group(2) is not None else None)


class DriveDescription:
    """A device file, loaded once; ``where`` prefixes error messages (e.g. the config key)."""

    def __init__(self, path: str | Path, node_id: int = 1) -> None:
        self.path = str(path)
        try:
            self.od = canopen.import_od(self.path, node_id=node_id)
        except FileNotFoundError:
            raise InputError(f"{self.path}: no such EDS/DCF file") from None
        except (configparser.Error, ValueError, KeyError, OSError) as exc:
            raise InputError(f"{self.path}: not a readable EDS/DCF: {exc}") from None
        if not len(self.od):
            raise InputError(f"{self.path}: no objects (not an EDS/DCF?)")

    @property
    def bundled(self) -> bool:
        """The simulated drive's own EDS (its manufacturer objects are known)."""
        return Path(self.path).resolve() == Path(BUNDLED_EDS).resolve()

    @property
    def name(self) -> str:
        info = self.od.device_information
        if info.product_name:
            return str(info.product_name)
        d = self.info(0x1008, 0)
        return str(d.default) if d is not None else Path(self.path).name

    @property
    def vendor(self) -> str:
        return str(self.od.device_information.vendor_name or "")

    def has(self, index: int, sub: int = 0) -> bool:
        return self.info(index, sub) is not None

    def info(self, index: int, sub: int = 0) -> ObjectInfo | None:
        if index not in self.od:
            return None
        obj = self.od[index]
        if isinstance(obj, (ODRecord, ODArray)):
            if sub not in obj:
                return None
            var = obj[sub]
        else:
            if sub != 0:
                return None
            var = obj
        return _info(var, index, sub)

    def name_of(self, index: int, sub: int = 0) -> str:
        i = self.info(index, sub)
        return i.label if i is not None else f"0x{index:04X}:{sub}"

    def resolve(self, ref: str | int, where: str) -> ObjectInfo:
        """An object given as ``0x6071``, ``"0x60C1:1"`` or its EDS name. A record or array
        given without sub-index means sub-index 1 (0 is its count). InputError names where."""
        if isinstance(ref, int):
            index, sub = ref, None
        else:
            parsed = parse_ref(ref)
            if parsed is None:
                return self._by_name(ref, where)
            index, sub = parsed
        if index not in self.od:
            raise InputError(f"{where}: object 0x{index:04X} is not in {Path(self.path).name}")
        obj = self.od[index]
        if sub is None:
            sub = 1 if isinstance(obj, (ODRecord, ODArray)) else 0
        i = self.info(index, sub)
        if i is None:
            raise InputError(f"{where}: 0x{index:04X} ({obj.name}) has no sub-index {sub} in "
                             f"{Path(self.path).name}")
        return i

    def _by_name(self, name: str, where: str) -> ObjectInfo:
        want = name.strip().lower()
        for obj in self.od.values():
            if isinstance(obj, (ODRecord, ODArray)):
                if obj.name.lower() == want and 1 in obj:
                    return self.info(obj.index, 1)  # type: ignore[return-value]
                for sub, var in obj.items():
                    if f"{obj.name} {var.name}".lower() == want:
                        return self.info(obj.index, sub)  # type: ignore[return-value]
            elif obj.name.lower() == want:
                return self.info(obj.index, 0)  # type: ignore[return-value]
        raise InputError(f"{where}: no object named {name!r} in {Path(self.path).name}")

    def pdo_count(self, kind: str) -> int:
        """RPDOs ("rpdo") or TPDOs ("tpdo") the device has (communication and mapping
        objects both present, numbered from 1 without gaps)."""
        comm, mapping = (0x1400, 0x1600) if kind == "rpdo" else (0x1800, 0x1A00)
        n = 0
        while n < 512 and comm + n in self.od and mapping + n in self.od:
            n += 1
        return n

    def supported_modes(self) -> tuple[str, ...] | None:
        """The modes 0x6502's default announces (None: the EDS has no 0x6502)."""
        i = self.info(0x6502, 0)
        if i is None or not isinstance(i.default, int):
            return None
        return tuple(name for bit, name in MODE_BITS.items() if i.default >> bit & 1)


def _info(var: ODVariable, index: int, sub: int) -> ObjectInfo:
    try:
        dtype: DataType | None = DataType(var.data_type) if var.data_type is not None else None
    except ValueError:
        dtype = None
    bits = {DataType.BOOLEAN: 8, DataType.INTEGER8: 8, DataType.UNSIGNED8: 8,
            DataType.INTEGER16: 16, DataType.UNSIGNED16: 16, DataType.INTEGER32: 32,
            DataType.UNSIGNED32: 32, DataType.REAL32: 32}.get(dtype, 0)  # type: ignore[arg-type]
    return ObjectInfo(index, sub, str(var.name), dtype, bits, str(var.access_type),
                      bool(var.pdo_mappable), var.default, var.min, var.max)


def load(path: str | Path | None, node_id: int = 1) -> DriveDescription:
    """The device file of an axis ("" / None: the simulated drive's bundled EDS)."""
    return DriveDescription(path or BUNDLED_EDS, node_id)


__all__ = ["BUNDLED_EDS", "MODE_BITS", "DriveDescription", "ObjectInfo",
           "load", "parse_ref"]
