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
    csp_tn = 0.0                 # 0x2012:3, s: velocity loop integral time (0: none)
    serial = 1                   # 0x1018:4

    [plant]
    model = "rigid"              # "rigid" stand-in, or a model of servo_rt.plant
    # model parameters ...

Several nodes (:class:`PlantFile`, ``servo-rt plant --bus N``; docs/plant.md): [drive] and
[plant] are the shared defaults, and each ``[[nodes]]`` table is one node on top of them::

    [[nodes]]
    node_id = 3                  # CANopen node-ID 1..127, unique per bus
    name = "elbow"               # joint name
    bus = 1                      # bus index 0..255 (default 0)
    [nodes.drive]                # DriveConfig keys of this node
    gear_motor_revs = 120
    [nodes.plant]                # [plant] / [plant.params] keys of this node
    mgl = 15.2                   # N*m, link side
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
    "csp_tn": (0.0, 1e3),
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
    csp_tn: float = 0.0
    serial: int = 1
    eds: str = ""                # servo-rt plant --eds: the dictionary of this EDS ("": ours)
    plant: Mapping[str, Any] = field(default_factory=lambda: {"model": "rigid"})

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "plant.toml") -> DriveConfig:
        for key in data:
            if key not in ("drive", "plant"):
                raise unknown_key(where, key, ("drive", "plant"))
        kwargs = drive_kwargs(_table(data, "drive", where, "drive"), where, "drive")
        return cls(**kwargs, plant=dict(_table(data, "plant", where, "plant",
                                               {"model": "rigid"})))

    @classmethod
    def load(cls, path: str | Path) -> DriveConfig:
        p = Path(path)
        return cls.from_mapping(_load_toml(p), str(p))


def _table(data: Mapping[str, Any], key: str, where: str, path: str,
           default: Mapping[str, Any] | None = None) -> Mapping[str, Any]:
    """data[key] as a table ({} or ``default`` if absent); ``path`` names it in the error."""
    value = data.get(key, {} if default is None else default)
    if not isinstance(value, Mapping):
        raise InputError(f"{where}: [{path}] must be a table, got {value!r}")
    return value


def drive_kwargs(drive: Mapping[str, Any], where: str, table: str) -> dict[str, Any]:
    """The checked :class:`DriveConfig` fields of a ``[drive]`` table (``table``: its path in
    the file, ``drive`` or ``nodes[2].drive``, for the messages)."""
    kwargs: dict[str, Any] = {}
    names = {f.name: f for f in fields(DriveConfig) if f.name not in ("plant", "eds")}
    for key, value in drive.items():
        if key not in names:
            raise unknown_key(where, f"{table}.{key}", names)
        lo, hi = _LIMITS[key]
        is_float = isinstance(names[key].default, float)
        if isinstance(value, bool) or not isinstance(value, (int, float) if is_float else int):
            raise InputError(f"{where}: {table}.{key}: expected a number, got {value!r}")
        if not lo <= value <= hi:
            raise InputError(f"{where}: {table}.{key}: {value} outside {lo}..{hi}")
        kwargs[key] = float(value) if is_float else value
    return kwargs


# ---------------------------------------------------------------------------- several nodes
NODE_KEYS = ("node_id", "name", "bus", "drive", "plant")
MAX_BUS = 255


@dataclass(frozen=True)
class NodeConfig:
    """One CiA 402 node (one joint) of a plant file."""

    node_id: int          # CANopen node-ID 1..127, unique on its bus
    name: str             # joint name (messages, log file names)
    bus: int              # bus index 0..255: `servo-rt plant --bus N` serves the nodes of bus N
    drive: DriveConfig    # [drive] + [nodes.drive]; drive.plant = [plant] + [nodes.plant]
    table: str = ""       # "nodes[2]" (0-based) in a [[nodes]] file, "" in the one-node form

    @property
    def plant_table(self) -> str:
        """The node's [plant] table as error messages name it."""
        return f"{self.table}.plant" if self.table else "plant"


@dataclass(frozen=True)
class PlantFile:
    """A plant TOML: one node ([drive] + [plant], the node-ID from the command line) or the
    nodes of a whole robot ([[nodes]] over shared [drive] / [plant] defaults)."""

    where: str                     # the file, first in every message
    nodes: tuple[NodeConfig, ...]
    multi: bool                    # the [[nodes]] form
    defaults: DriveConfig | None = None   # [[nodes]]: the shared [drive] and [plant]

    @property
    def buses(self) -> tuple[int, ...]:
        return tuple(sorted({n.bus for n in self.nodes}))

    def on_bus(self, bus: int | None) -> tuple[NodeConfig, ...]:
        """The nodes one process serves: those of ``bus`` (all if None and there is one)."""
        if bus is None:
            if len(self.buses) > 1:
                raise InputError(f"{self.where}: the nodes are on buses "
                                 f"{', '.join(map(str, self.buses))}: choose one with --bus "
                                 "(one process per bus)")
            return self.nodes
        got = tuple(n for n in self.nodes if n.bus == bus)
        if not got:
            raise InputError(f"{self.where}: --bus {bus}: no [[nodes]] table with bus = {bus} "
                             f"(buses here: {', '.join(map(str, self.buses))})")
        return got

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "plant.toml",
                     node_id: int | None = None) -> PlantFile:
        """``node_id``: the one node's ID (the one-node form; default 1); with [[nodes]] the IDs
        come from the file and giving one here is an error."""
        if "nodes" not in data:
            cfg = DriveConfig.from_mapping(data, where)
            return cls(where, (NodeConfig(1 if node_id is None else node_id, "", 0, cfg),),
                       False)
        if node_id is not None:
            raise InputError(f"{where}: --node-id: the node-IDs of a [[nodes]] file come from "
                             "its nodes[].node_id")
        for key in data:
            if key not in ("drive", "plant", "nodes"):
                raise unknown_key(where, key, ("drive", "plant", "nodes"))
        raw = data["nodes"]
        if not isinstance(raw, list) or not raw or not all(isinstance(t, Mapping) for t in raw):
            raise InputError(f"{where}: nodes: must be one or more [[nodes]] tables")
        shared_drive = drive_kwargs(_table(data, "drive", where, "drive"), where, "drive")
        shared_plant = dict(_table(data, "plant", where, "plant", {"model": "rigid"}))
        nodes = [_node(t, i, where, shared_drive, shared_plant) for i, t in enumerate(raw)]
        defaults = DriveConfig(**shared_drive, plant=shared_plant)
        seen: dict[tuple[int, int], str] = {}
        names: dict[str, str] = {}
        for n in nodes:
            other = seen.setdefault((n.bus, n.node_id), n.table)
            if other != n.table:
                raise InputError(f"{where}: {n.table}.node_id: {n.node_id} is already the "
                                 f"node-ID of {other} on bus {n.bus} (unique per bus)")
            other = names.setdefault(n.name, n.table)
            if other != n.table:
                raise InputError(f"{where}: {n.table}.name: {n.name!r} is already the name of "
                                 f"{other}")
        return cls(where, tuple(nodes), True, defaults)

    @classmethod
    def load(cls, path: str | Path, node_id: int | None = None) -> PlantFile:
        p = Path(path)
        return cls.from_mapping(_load_toml(p), str(p), node_id)


def flat_plant(t: Mapping[str, Any], where: str, table: str) -> dict[str, Any]:
    """A [plant] table with its [plant.params] keys moved up beside model and substeps (the
    drive accepts both layouts); a key given in both places is an error."""
    out = {k: v for k, v in t.items() if k != "params"}
    params = t.get("params", {})
    if not isinstance(params, Mapping):
        raise InputError(f"{where}: {table}.params: must be a table")
    for key, value in params.items():
        if key in out:
            raise InputError(f"{where}: {table}.{key}: given both in [{table}] and in "
                             f"[{table}.params]")
        out[key] = value
    return out


def merge_plant(shared: Mapping[str, Any], own: Mapping[str, Any]) -> dict[str, Any]:
    """A node's [plant] (both flat, :func:`flat_plant`): its own keys over the shared ones. A
    node that names another model than the shared one inherits nothing of [plant]."""
    if "model" in own and own["model"] != shared.get("model", "rigid"):
        return dict(own)
    return {**shared, **own}


def _node(t: Mapping[str, Any], i: int, where: str, shared_drive: Mapping[str, Any],
          shared_plant: Mapping[str, Any]) -> NodeConfig:
    table = f"nodes[{i}]"
    for key in t:
        if key not in NODE_KEYS:
            raise unknown_key(where, f"{table}.{key}", NODE_KEYS)
    for key in ("node_id", "name"):
        if key not in t:
            raise InputError(f"{where}: {table}: missing key {key!r} (every [[nodes]] table "
                             "has node_id and name)")
    node_id, name, bus = t["node_id"], t["name"], t.get("bus", 0)
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
        raise InputError(f"{where}: {table}.node_id: must be an integer 1..127, got {node_id!r}")
    if not isinstance(name, str) or not name or not name.replace("_", "").isalnum():
        raise InputError(f"{where}: {table}.name: must be a non-empty name of letters, digits "
                         f"and _, got {name!r}")
    if isinstance(bus, bool) or not isinstance(bus, int) or not 0 <= bus <= MAX_BUS:
        raise InputError(f"{where}: {table}.bus: must be an integer 0..{MAX_BUS}, got {bus!r}")
    own_drive = drive_kwargs(_table(t, "drive", where, f"{table}.drive"), where,
                             f"{table}.drive")
    own_plant = flat_plant(_table(t, "plant", where, f"{table}.plant"), where, f"{table}.plant")
    plant = merge_plant(flat_plant(shared_plant, where, "plant"), own_plant)
    cfg = DriveConfig(**{**shared_drive, **own_drive}, plant=plant)
    return NodeConfig(node_id, name, bus, cfg, table)


def _load_toml(p: Path) -> dict[str, Any]:
    text = read_text(p)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: invalid TOML: {exc}") from None



def example_plant_config_path() -> Path:
    """The simulated drive of the daemon's example (``servo_rt/data/plant-sim.toml``, the
    counterpart of ``axis-sim.toml``): what ``servo-rt plant`` runs without ``--config``."""
    return Path(__file__).resolve().parents[1] / "data" / "plant-sim.toml"


def bare_drive_config_path() -> Path:
    """The bare drive (``servo_rt/data/drive-bare.toml``: the defaults of
    :class:`DriveConfig` around the rigid stand-in), for ``servo-rt plant --config``."""
    return Path(__file__).resolve().parents[1] / "data" / "drive-bare.toml"
