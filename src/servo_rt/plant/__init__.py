"""Plant models (C core, csrc/plant.c): two-mass-spring, Spong's flexible joint, HD arm.

Parameter sets with units and sources are in :mod:`servo_rt.plant.params`
(table: docs/plant.md); :class:`Plant` owns the C struct.
"""
from servo_rt.plant.config import load_plant, params_from_mapping, plant_from_table
from servo_rt.plant.model import Measurement, Plant, PlantParams, hd_spring_torque
from servo_rt.plant.params import PARAM_CLASSES, HdArmParams, SpongParams, TwoMassParams


def drive_port(model: str, params: dict, cfg: object, where: str = "plant.toml",
               table: str = "plant") -> object:
    """PlantPort of a C plant model for the simulated drive (see servo_rt.plant.drive)."""
    from servo_rt.plant.drive import drive_port as make

    return make(model, params, cfg, where, table)

__all__ = ["PARAM_CLASSES", "HdArmParams", "Measurement", "Plant", "PlantParams", "SpongParams",
           "TwoMassParams", "drive_port", "hd_spring_torque", "load_plant", "params_from_mapping",
           "plant_from_table"]
