"""The simulated drive's object dictionary (and thereby its shipped EDS)."""
from __future__ import annotations

import configparser
from typing import Any

from servo_rt.canopen.eds import DeviceInfo
from servo_rt.canopen.od import DataType as T
from servo_rt.canopen.od import ObjectDictionary, Variable
from servo_rt.canopen.pdo import PdoMapping
from servo_rt.cia402 import objects as o
from servo_rt.drive.config import DriveConfig

VENDOR_ID = 0x00000000          # no CiA vendor-ID: a simulator
PRODUCT_CODE = 0x00000402
REVISION = 0x00010000
DEVICE_NAME = "servo-rt simulated harmonic drive"
N_RPDO = 2
N_TPDO = 3

DEVICE_INFO = DeviceInfo("servo-rt", VENDOR_ID, DEVICE_NAME, PRODUCT_CODE, REVISION,
                         N_RPDO, N_TPDO,
                         "CiA 402 servo drive (CST, CSP, CSV, IP) simulated by servo-rt")

# Default PDO mappings (index, sub), CiA 402-style.
DEFAULT_TPDO: tuple[tuple[tuple[int, int], ...], ...] = (
    ((o.STATUSWORD, 0), (o.POSITION_ACTUAL, 0)),
    ((o.VELOCITY_ACTUAL, 0), (o.TORQUE_ACTUAL, 0)),
    ((o.LINK_STATE, 1), (o.LINK_STATE, 2)),
)
DEFAULT_RPDO: tuple[tuple[tuple[int, int], ...], ...] = (
    ((o.CONTROLWORD, 0), (o.TARGET_TORQUE, 0)),
    ((o.TARGET_POSITION, 0), (o.TORQUE_OFFSET, 0)),
)


def _v(index: int, sub: int, name: str, dtype: T, access: str = "rw", default: object = 0,
       **kw: object) -> Variable:
    return Variable(index, sub, name, dtype, access, default, **kw)  # type: ignore[arg-type]


def build_od(node_id: int, cfg: DriveConfig) -> ObjectDictionary:
    od = ObjectDictionary()
    od.add_var(_v(o.DEVICE_TYPE, 0, "Device type", T.UNSIGNED32, "ro", 0x00020192))
    od.add_var(_v(o.ERROR_REGISTER, 0, "Error register", T.UNSIGNED8, "ro", 0, pdo_mappable=True))
    od.add_var(_v(o.COB_ID_SYNC, 0, "COB-ID SYNC", T.UNSIGNED32, "rw", 0x80))
    od.add_var(_v(o.COMM_CYCLE_PERIOD, 0, "Communication cycle period", T.UNSIGNED32, "rw",
                  cfg.period_us, low=50, high=100_000, unit="us"))
    od.add_var(_v(o.DEVICE_NAME, 0, "Manufacturer device name", T.VISIBLE_STRING, "const",
                  DEVICE_NAME))
    od.add_var(_v(o.HW_VERSION, 0, "Manufacturer hardware version", T.VISIBLE_STRING, "const",
                  "simulated"))
    od.add_var(_v(o.SW_VERSION, 0, "Manufacturer software version", T.VISIBLE_STRING, "const",
                  "servo-rt 0.1.0"))
    od.add_var(_v(o.COB_ID_EMCY, 0, "COB-ID EMCY", T.UNSIGNED32, "ro", 0x80 + node_id,
                  eds_default="$NODEID+0x80"))
    od.add_var(_v(o.PRODUCER_HEARTBEAT, 0, "Producer heartbeat time", T.UNSIGNED16, "rw",
                  cfg.heartbeat_ms, unit="ms"))
    od.add_record(o.IDENTITY, "Identity object", [
        _v(o.IDENTITY, 1, "Vendor-ID", T.UNSIGNED32, "ro", VENDOR_ID),
        _v(o.IDENTITY, 2, "Product code", T.UNSIGNED32, "ro", PRODUCT_CODE),
        _v(o.IDENTITY, 3, "Revision number", T.UNSIGNED32, "ro", REVISION),
        _v(o.IDENTITY, 4, "Serial number", T.UNSIGNED32, "ro", cfg.serial),
    ])
    od.add_var(_v(o.SYNC_OVERFLOW, 0, "Synchronous counter overflow value", T.UNSIGNED8, "rw",
                  0, high=240))
    for n in range(1, N_RPDO + 1):
        base = (0x200, 0x300)[n - 1]
        od.add_record(0x1400 + n - 1, f"RPDO {n} communication parameter", [
            _v(0x1400 + n - 1, 1, "COB-ID used by RPDO", T.UNSIGNED32, "rw", base + node_id,
               eds_default=f"$NODEID+0x{base:X}"),
            _v(0x1400 + n - 1, 2, "Transmission type", T.UNSIGNED8, "rw", 1),
        ])
        _add_mapping(od, 0x1600 + n - 1, f"RPDO {n} mapping parameter", DEFAULT_RPDO[n - 1])
    for n in range(1, N_TPDO + 1):
        base = (0x180, 0x280, 0x380)[n - 1]
        od.add_record(0x1800 + n - 1, f"TPDO {n} communication parameter", [
            _v(0x1800 + n - 1, 1, "COB-ID used by TPDO", T.UNSIGNED32, "rw", base + node_id,
               eds_default=f"$NODEID+0x{base:X}"),
            _v(0x1800 + n - 1, 2, "Transmission type", T.UNSIGNED8, "rw", 1),
            _v(0x1800 + n - 1, 3, "Inhibit time", T.UNSIGNED16, "rw", 0),
            _v(0x1800 + n - 1, 5, "Event timer", T.UNSIGNED16, "rw", 0),
        ])
        _add_mapping(od, 0x1A00 + n - 1, f"TPDO {n} mapping parameter", DEFAULT_TPDO[n - 1])

    od.add_var(_v(o.SYNC_TIMEOUT, 0, "SYNC loss timeout", T.UNSIGNED32, "rw",
                  cfg.sync_timeout_us, unit="us"))
    od.add_var(_v(o.RPDO_TIMEOUT, 0, "RPDO timeout in SYNC cycles", T.UNSIGNED16, "rw",
                  cfg.rpdo_timeout_syncs))
    od.add_record(o.CSP_GAINS, "Drive position/velocity loop gains", [
        _v(o.CSP_GAINS, 1, "kp (N*m/rad, motor side)", T.REAL32, "rw", cfg.csp_kp, low=0.0),
        _v(o.CSP_GAINS, 2, "kd (N*m*s/rad, motor side)", T.REAL32, "rw", cfg.csp_kd, low=0.0),
        _v(o.CSP_GAINS, 3, "Tn velocity integral time (s)", T.REAL32, "rw", cfg.csp_tn,
           low=0.0),
    ])
    od.add_record(o.LINK_STATE, "Link state (analysis)", [
        _v(o.LINK_STATE, 1, "Link position (rad, link side)", T.REAL32, "ro", 0.0,
           pdo_mappable=True),
        _v(o.LINK_STATE, 2, "Link tip acceleration (m/s^2)", T.REAL32, "ro", 0.0,
           pdo_mappable=True),
    ])

    od.add_var(_v(o.ERROR_CODE, 0, "Error code", T.UNSIGNED16, "ro", 0, pdo_mappable=True))
    od.add_var(_v(o.CONTROLWORD, 0, "Controlword", T.UNSIGNED16, "rw", 0, pdo_mappable=True))
    od.add_var(_v(o.STATUSWORD, 0, "Statusword", T.UNSIGNED16, "ro", 0, pdo_mappable=True))
    od.add_var(_v(o.QUICK_STOP_OPTION, 0, "Quick stop option code", T.INTEGER16, "rw", 2,
                  low=0, high=8))
    od.add_var(_v(o.MODES_OF_OPERATION, 0, "Modes of operation", T.INTEGER8, "rw", 10,
                  pdo_mappable=True))
    od.add_var(_v(o.MODES_DISPLAY, 0, "Modes of operation display", T.INTEGER8, "ro", 10,
                  pdo_mappable=True))
    od.add_var(_v(o.POSITION_ACTUAL, 0, "Position actual value", T.INTEGER32, "ro", 0,
                  pdo_mappable=True, unit="counts"))
    od.add_var(_v(o.VELOCITY_ACTUAL, 0, "Velocity actual value", T.INTEGER32, "ro", 0,
                  pdo_mappable=True, unit="counts/s"))
    od.add_var(_v(o.TARGET_TORQUE, 0, "Target torque", T.INTEGER16, "rw", 0, pdo_mappable=True,
                  unit="per mille"))
    od.add_var(_v(o.MAX_TORQUE, 0, "Max torque", T.UNSIGNED16, "rw", cfg.max_torque_permille,
                  low=0, high=32767, unit="per mille"))
    od.add_var(_v(o.MOTOR_RATED_TORQUE, 0, "Motor rated torque", T.UNSIGNED32, "ro",
                  cfg.rated_torque_mNm, unit="mN*m"))
    od.add_var(_v(o.TORQUE_ACTUAL, 0, "Torque actual value", T.INTEGER16, "ro", 0,
                  pdo_mappable=True, unit="per mille"))
    od.add_var(_v(o.TARGET_POSITION, 0, "Target position", T.INTEGER32, "rw", 0,
                  pdo_mappable=True, unit="counts"))
    od.add_record(o.ENCODER_RESOLUTION, "Position encoder resolution", [
        _v(o.ENCODER_RESOLUTION, 1, "Encoder increments", T.UNSIGNED32, "ro", cfg.encoder_counts),
        _v(o.ENCODER_RESOLUTION, 2, "Motor revolutions", T.UNSIGNED32, "ro", 1),
    ], kind="ARRAY")
    od.add_record(o.GEAR_RATIO, "Gear ratio", [
        _v(o.GEAR_RATIO, 1, "Motor revolutions", T.UNSIGNED32, "ro", cfg.gear_motor_revs),
        _v(o.GEAR_RATIO, 2, "Shaft revolutions", T.UNSIGNED32, "ro", cfg.gear_shaft_revs),
    ], kind="ARRAY")
    od.add_var(_v(o.VELOCITY_OFFSET, 0, "Velocity offset", T.INTEGER32, "rw", 0,
                  pdo_mappable=True, unit="counts/s"))
    od.add_var(_v(o.TORQUE_OFFSET, 0, "Torque offset", T.INTEGER16, "rw", 0, pdo_mappable=True,
                  unit="per mille"))
    od.add_record(o.IP_DATA, "Interpolation data record", [
        _v(o.IP_DATA, 1, "Interpolation data record 1", T.INTEGER32, "rw", 0, pdo_mappable=True,
           unit="counts"),
    ], kind="ARRAY")
    od.add_record(o.IP_PERIOD, "Interpolation time period", [
        _v(o.IP_PERIOD, 1, "Interpolation time period value", T.UNSIGNED8, "rw", 0),
        _v(o.IP_PERIOD, 2, "Interpolation time index", T.INTEGER8, "rw", -3, low=-6, high=0),
    ])
    od.add_var(_v(o.TARGET_VELOCITY, 0, "Target velocity", T.INTEGER32, "rw", 0,
                  pdo_mappable=True, unit="counts/s"))
    od.add_var(_v(o.SUPPORTED_MODES, 0, "Supported drive modes", T.UNSIGNED32, "ro",
                  o.SUPPORTED_MODES_BITS))
    _finish_mappings(od)
    return od


def _add_mapping(od: ObjectDictionary, index: int, name: str,
                 pairs: tuple[tuple[int, int], ...]) -> None:
    """Mapping record with ``len(pairs)`` mapped; entries filled in by _finish_mappings."""
    subs = [_v(index, s, f"Mapped object {s}", T.UNSIGNED32, "rw", 0) for s in range(1, 9)]
    obj = od.add_record(index, name, subs, sub0_access="rw")
    obj.subs[0].name = "Number of mapped objects"
    obj.subs[0].high = 8
    obj.subs[0].default = obj.subs[0].value = len(pairs)


def _finish_mappings(od: ObjectDictionary) -> None:
    """Fill in the default mapping entries once every mapped object exists."""
    tables = [(0x1600 + i, p) for i, p in enumerate(DEFAULT_RPDO)]
    tables += [(0x1A00 + i, p) for i, p in enumerate(DEFAULT_TPDO)]
    for index, pairs in tables:
        for s, entry in enumerate(PdoMapping.from_od(od, pairs).encoded_entries(), 1):
            var = od.var(index, s)
            var.default = var.value = entry


def eds_text() -> str:
    """The EDS of the drive (node-ID independent: COB-IDs are written as $NODEID+...)."""
    from servo_rt.canopen.eds import write_eds

    return write_eds(build_od(1, DriveConfig()), DEVICE_INFO, "servo_rt_drive.eds")


def pdo_counts(od: ObjectDictionary) -> tuple[int, int]:
    """(RPDOs, TPDOs) of a dictionary: the consecutive 0x1400 + n / 0x1800 + n records that
    have their mapping record (at most 4 each, what the C drive cycle serves)."""
    def count(comm: int, mapping: int) -> int:
        n = 0
        while n < 4 and comm + n in od.objects and mapping + n in od.objects:
            n += 1
        return n

    return count(0x1400, 0x1600), count(0x1800, 0x1A00)


def make_od(node_id: int, cfg: DriveConfig) -> ObjectDictionary:
    """The drive's dictionary: ours (:func:`build_od`), or that of ``cfg.eds``."""
    return od_from_eds(cfg.eds, node_id) if cfg.eds else build_od(node_id, cfg)


_ACCESS = {"ro": "ro", "wo": "wo", "rw": "rw", "rwr": "rw", "rww": "rw", "const": "const"}


def od_from_eds(path: str, node_id: int) -> ObjectDictionary:
    """The dictionary of an EDS/DCF (``servo-rt plant --eds``): every object of the file with
    its type, access, limits, PDO mapping flag and default ($NODEID resolved). Objects of a
    type the drive does not model (64-bit, DOMAIN, ...) are left out: an SDO request for one
    is answered with abort 0x06020000 like any other missing object."""
    import canopen

    from servo_rt.errors import InputError

    try:
        src = canopen.objectdictionary.import_od(path, node_id)
    except (OSError, ValueError, KeyError, TypeError, configparser.Error) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{path}: not a readable EDS/DCF: {why}") from None
    od = ObjectDictionary()
    for index in sorted(src.indices):
        try:
            _add_eds_object(od, src[index])
        except (ValueError, TypeError) as exc:
            raise InputError(f"{path}: object 0x{index:04X}: {exc}") from None
    return od


def _eds_variable(v: Any) -> Variable | None:
    """One python-canopen ODVariable as ours (None: a type the drive does not model)."""
    if v.data_type not in {int(t) for t in T}:
        return None
    dtype = T(v.data_type)
    default: object = v.default if v.default is not None else (
        "" if dtype == T.VISIBLE_STRING else 0)
    if dtype == T.REAL32:
        default = float(default)  # type: ignore[arg-type]
    elif dtype != T.VISIBLE_STRING:
        default = int(default)  # type: ignore[call-overload]
    return _v(v.index, v.subindex, v.name, dtype, _ACCESS.get(v.access_type, "rw"), default,
              low=v.min, high=v.max, pdo_mappable=bool(v.pdo_mappable))


def _add_eds_object(od: ObjectDictionary, obj: Any) -> None:
    from canopen.objectdictionary import ODArray, ODRecord

    if not isinstance(obj, (ODRecord, ODArray)):
        var = _eds_variable(obj)
        if var is not None:
            od.add_var(var)
        return
    subs = [x for x in (_eds_variable(s) for k, s in sorted(obj.subindices.items()) if k)
            if x is not None]
    if not subs:
        return
    top = obj.subindices.get(0)
    rec = od.add_record(obj.index, obj.name, subs, "ARRAY" if isinstance(obj, ODArray)
                        else "RECORD", _ACCESS.get(top.access_type, "ro") if top else "ro")
    if top is not None and top.default is not None:
        rec.subs[0].default = rec.subs[0].value = int(top.default)
        rec.subs[0].high = max(s.sub for s in subs)


def check_eds(path: str, node_id: int) -> ObjectDictionary:
    """The dictionary of ``path`` if the simulated drive can run it: the objects of its cyclic
    path present (one line naming the file and the missing object otherwise)."""
    from servo_rt.errors import InputError

    od = od_from_eds(path, node_id)
    need = [(o.DEVICE_TYPE, 0), (o.COB_ID_SYNC, 0), (o.COMM_CYCLE_PERIOD, 0), (o.COB_ID_EMCY, 0),
            (o.ERROR_REGISTER, 0), (o.ERROR_CODE, 0), (o.CONTROLWORD, 0), (o.STATUSWORD, 0),
            (o.MODES_OF_OPERATION, 0), (o.MODES_DISPLAY, 0), (o.POSITION_ACTUAL, 0),
            (o.VELOCITY_ACTUAL, 0), (o.TORQUE_ACTUAL, 0)]
    for index, sub in need:
        if (index, sub) not in od:
            raise InputError(f"{path}: 0x{index:04X}:{sub}: the simulated drive needs this "
                             "object (its cyclic path reads or writes it)")
    if pdo_counts(od) == (0, 0):
        raise InputError(f"{path}: no PDO (0x1400/0x1600, 0x1800/0x1A00 records)")
    return od
