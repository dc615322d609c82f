"""Adapter of the C plant models to the simulated drive (servo_rt.drive.plant_port.PlantPort).

``servo-rt plant --config plant.toml`` with ``[plant] model = "hd_arm"`` (or "two_mass",
"spong"), ``substeps``, and the model's parameters in ``[plant.params]`` (the layout of
``servo-rt sim --config``, so one file serves both) or directly in ``[plant]``.  For the HD
arm the gear ratio N and the encoder resolution default to the drive's own objects
(0x6091 gear ratio, 0x608F encoder counts); giving them in [plant] with different values
is an error, since the drive would then scale positions wrongly.
"""
from __future__ import annotations

from typing import Any

from servo_rt.drive.plant_port import Measurements
from servo_rt.errors import InputError
from servo_rt.inputs import unknown_key
from servo_rt.plant.config import params_from_mapping, unknown_model
from servo_rt.plant.model import Plant
from servo_rt.plant.params import PARAM_CLASSES, HdArmParams


class PlantDrivePort:
    """PlantPort over a :class:`Plant` (one control period per step, torque held)."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant

    def reset(self) -> Measurements:
        self.plant.set_state([0.0, 0.0, 0.0, 0.0], 0.0)
        self.plant.cdata.tau = 0.0
        return self.measure()

    def step(self, torque_Nm: float, dt: float) -> Measurements:
        self.plant.step(torque_Nm, dt)
        return self.measure()

    def measure(self) -> Measurements:
        m = self.plant.measure()
        tip = m.tip_acc if isinstance(self.plant.params, HdArmParams) else 0.0
        return Measurements(m.motor_q, m.motor_v, float(self.plant.cdata.tau), m.link_q, tip)


def drive_port(model: str, params: dict[str, Any], cfg: Any,
               where: str = "plant.toml", table: str = "plant") -> PlantDrivePort:
    """The plant of the drive's ``[plant]`` table; ``where`` (the file) starts every error,
    which names the table the key is in (``plant.X`` or ``plant.params.X``; ``table`` is
    that table's path, e.g. ``nodes[2].plant`` for a node of a multi-node file)."""
    if model not in PARAM_CLASSES:
        raise unknown_model(where, model, ("rigid",), table)
    names = PARAM_CLASSES[model].names()
    values = dict(params)
    nested = values.pop("params", None)  # the layout of `servo-rt sim`: [plant.params]
    for key in values:
        if key != "substeps" and key not in names:
            raise unknown_key(where, f"{table}.{key}", ("model", "substeps", "params", *names))
    if nested is not None:
        if not isinstance(nested, dict):
            raise InputError(f"{where}: {table}.params: must be a table")
        for key in nested:
            if key not in names:
                raise unknown_key(where, f"{table}.params.{key}", names)
        dup = sorted(set(nested) & set(values) - {"substeps"})
        if dup:
            raise InputError(f"{where}: {table}.{dup[0]}: given both in [{table}] and in "
                             f"[{table}.params]")
        values.update(nested)
    substeps = values.pop("substeps", 4)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise InputError(f"{where}: {table}.substeps: must be an integer >= 1, "
                         f"got {substeps!r}")
    if model == "hd_arm":
        ratio = float(cfg.gear_motor_revs) / float(cfg.gear_shaft_revs)
        counts = float(cfg.encoder_counts)
        drive = table[: -len("plant")] + "drive"
        for key, drive_value, obj in (("N", ratio, f"{drive}.gear_motor_revs/gear_shaft_revs"),
                                      ("enc_counts", counts, f"{drive}.encoder_counts")):
            if key in values and float(values[key]) != drive_value:
                raise InputError(f"{where}: {table}.{key} = {values[key]} disagrees with {obj} "
                                 f"= {drive_value:g}; leave {table}.{key} out to use the "
                                 "drive's")
            values[key] = drive_value
    scope = "" if table == "plant" else f"{table[: -len('.plant')]}: "
    p = params_from_mapping(model, values, where, f"{table}.params", scope)
    return PlantDrivePort(Plant(p, substeps))
