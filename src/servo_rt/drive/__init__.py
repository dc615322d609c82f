"""The simulated CiA 402 drive: a CANopen slave around a plant model."""
from servo_rt.drive.plant_port import Measurements, PlantPort, RigidInertia
from servo_rt.drive.sim import DriveConfig, SimulatedDrive

__all__ = ["DriveConfig", "Measurements", "PlantPort", "RigidInertia", "SimulatedDrive"]
