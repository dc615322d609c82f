"""Bus layer: open a python-can bus from configuration and check the cyclic bus load."""
from servo_rt.bus.config import BusConfig, netns_is_private, open_bus
from servo_rt.bus.load import BusLoad, CyclicFrame, check_bus_load, frame_bits_worst_case

__all__ = [
    "BusConfig",
    "BusLoad",
    "CyclicFrame",
    "check_bus_load",
    "frame_bits_worst_case",
    "netns_is_private",
    "open_bus",
]
