"""Offline closed-loop simulator: C axis tick (segments -> FF -> PID) against a C plant.

:func:`simulate` runs many 0.5 ms periods per C call and returns numpy arrays;
:mod:`servo_rt.sim.scenario` builds plant + axis + trajectory from a description.
"""
from servo_rt.sim.closedloop import GravityFF, SimResult, simulate

__all__ = ["GravityFF", "SimResult", "simulate"]
