"""Configuration of the simulated drive (``servo-rt plant --config plant.toml``).

Without ``--config``, ``servo-rt plant`` runs :func:`example_plant_config_path` (the drive of
the daemon's example ``axis-sim.toml``: 65536 counts, 1:80, the harmonic-drive arm); the
dataclass defaults below are the bare drive of the unit tests and the shipped EDS.

    [drive]                      # all optional; defaults below
    period_us = 500              # 0x1006 default: physics step per SYNC, us
    rated_torque_mNm = 1000      # 0x6076
    max_torque_permille = 3000   # 0x6072
    encoder_counts = 16384       # 0x608F:1 per 0x608F:2 = 1 motor revolution
    gear_motor_revs = 100        # 0x6091:1
    gear_shaft_revs = 1          # 0x6091:2
    heartbeat_ms = 100           # 0x1017
    sync_timeout_us = 50000      # 0x2010 (0: off)
    rpdo_timeout_syncs = 20      # 0x2011 (0: off)
    csp_kp = 2.0                 # 0x2012:1, N*m/rad motor side
    csp_kd = 0.02                # 0x2012:2, N*m*s/rad motor side
    serial = 1                   # 0x1018:4

    [plant]
    model = "rigid"              # "rigid" stand-in, or a model of servo_rt.plant
    # model parameters ...
"""
from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from servo_rt.errors import InputError
from servo_rt.inputs import read_text, unknown_key

_LIMITS: dict[str, tuple[float, float]] = {
    "period_us": (50, 100_000),
    "rated_torque_mNm": (1, 2**31 - 1),
    "max_torque_permille": (1, 32767),
    "encoder_counts": (1, 2**31 - 1),
    "gear_motor_revs": (1, 2**31 - 1),
    "gear_shaft_revs": (1, 2**31 - 1),
    "heartbeat_ms": (0, 65535),
    "sync_timeout_us": (0, 2**32 - 1),
    "rpdo_timeout_syncs": (0, 65535),
    "csp_kp": (0.0, 1e6),
    "csp_kd": (0.0, 1e6),
    "serial": (0, 2**32 - 1),
}


@dataclass(frozen=True)
class DriveConfig:
    period_us: int = 500
    rated_torque_mNm: int = 1000
    max_torque_permille: int = 3000
    encoder_counts: int = 16384
    gear_motor_revs: int = 100
    gear_shaft_revs: int = 1
    heartbeat_ms: int = 100
    sync_timeout_us: int = 50_000
    rpdo_timeout_syncs: int = 20
    csp_kp: float = 2.0
    csp_kd: float = 0.02
    serial: int = 1
    plant: Mapping[str, Any] = field(default_factory=lambda: {"model": "rigid"})

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "plant.toml") -> DriveConfig:
        for key in data:
            if key not in ("drive", "plant"):
                raise unknown_key(where, key, ("drive", "plant"))
        drive = data.get("drive", {})
        if not isinstance(drive, Mapping):
            raise InputError(f"{where}: [drive] must be a table")
        kwargs: dict[str, Any] = {}
        names = {f.name: f for f in fields(cls) if f.name != "plant"}
        for key, value in drive.items():
            if key not in names:
                raise unknown_key(where, f"drive.{key}", names)
            lo, hi = _LIMITS[key]
            is_float = isinstance(names[key].default, float)
            if isinstance(value, bool) or not isinstance(value, (int, float) if is_float else int):
                raise InputError(f"{where}: drive.{key}: expected a number, got {value!r}")
            if not lo <= value <= hi:
                raise InputError(f"{where}: drive.{key}: {value} outside {lo}..{hi}")
            kwargs[key] = float(value) if is_float else value
        plant = data.get("plant", {"model": "rigid"})
        if not isinstance(plant, Mapping):
            raise InputError(f"{where}: [plant] must be a table")
        return cls(**kwargs, plant=dict(plant))

    @classmethod
    def load(cls, path: str | Path) -> DriveConfig:
        p = Path(path)
        text = read_text(p)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{p}: invalid TOML: {exc}") from None
        return cls.from_mapping(data, str(p))


def example_plant_config_path() -> Path:
    """The simulated drive of the daemon's example (``servo_rt/data/plant-sim.toml``, the
    counterpart of ``axis-sim.toml``): what ``servo-rt plant`` runs without ``--config``."""
    return Path(__file__).resolve().parents[1] / "data" / "plant-sim.toml"


def bare_drive_config_path() -> Path:
    """The bare drive (``servo_rt/data/drive-bare.toml``: the defaults of
    :class:`DriveConfig` around the rigid stand-in), for ``servo-rt plant --config``."""
    return Path(__file__).resolve().parents[1] / "data" / "drive-bare.toml"
