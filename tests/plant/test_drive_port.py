"""The adapter the simulated drive uses (servo_rt.drive.plant_port.PlantPort)."""
from __future__ import annotations

from dataclasses import dataclass

import pytest

from servo_rt.errors import InputError
from servo_rt.plant import HdArmParams, Plant, drive_port


@dataclass
class Cfg:
    gear_motor_revs: int = 80
    gear_shaft_revs: int = 1
    encoder_counts: int = 65536


def test_drive_port_steps_like_the_plant():
    port = drive_port("hd_arm", {"J_l": 0.1, "substeps": 4}, Cfg())
    ref = Plant(HdArmParams(J_l=0.1), 4)
    assert port.reset().motor_q == 0.0
    for _ in range(20):
        m = port.step(0.3, 0.0005)
        ref.step(0.3, 0.0005)
    r = ref.measure()
    assert (m.motor_q, m.link_q, m.link_tip_acc, m.torque) == (r.motor_q, r.link_q, r.tip_acc,
                                                               0.3)


def test_drive_port_takes_gear_and_encoder_from_the_drive():
    port = drive_port("hd_arm", {}, Cfg(gear_motor_revs=100, encoder_counts=16384))
    assert port.plant.params.N == 100 and port.plant.params.enc_counts == 16384
    with pytest.raises(InputError, match="plant.N"):
        drive_port("hd_arm", {"N": 80}, Cfg(gear_motor_revs=100))
    with pytest.raises(InputError, match="J_l"):
        drive_port("hd_arm", {"Jl": 0.1}, Cfg())


def test_one_plant_file_serves_the_drive_and_the_simulator() -> None:
    """[plant.params] (the sim layout) and inline [plant] keys give the same drive plant."""
    from servo_rt.drive.config import DriveConfig
    from servo_rt.drive.process import make_plant
    from servo_rt.errors import InputError

    base = {"drive": {"encoder_counts": 65536, "gear_motor_revs": 80}}
    nested = DriveConfig.from_mapping({**base, "plant": {"model": "hd_arm", "substeps": 2,
                                                         "params": {"J_l": 0.12}}})
    inline = DriveConfig.from_mapping({**base, "plant": {"model": "hd_arm", "substeps": 2,
                                                         "J_l": 0.12}})
    a, b = make_plant(nested), make_plant(inline)
    for _ in range(50):
        ma, mb = a.step(0.3, 0.0005), b.step(0.3, 0.0005)
    assert ma == mb and ma.motor_q != 0.0
    both = DriveConfig.from_mapping({**base, "plant": {"model": "hd_arm", "J_l": 0.1,
                                                       "params": {"J_l": 0.12}}})
    with pytest.raises(InputError, match="J_l: given both"):
        make_plant(both)
