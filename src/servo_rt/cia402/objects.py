"""Object indices of CiA 301 / CiA 402 used by servo-rt, and the modes of operation."""
from __future__ import annotations

from enum import IntEnum

DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
COMM_CYCLE_PERIOD = 0x1006      # us
DEVICE_NAME = 0x1008
HW_VERSION = 0x1009
SW_VERSION = 0x100A
COB_ID_EMCY = 0x1014
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017     # ms
IDENTITY = 0x1018               # 1 vendor-ID, 2 product code, 3 revision, 4 serial
SYNC_OVERFLOW = 0x1019

SYNC_TIMEOUT = 0x2010           # manufacturer: SYNC loss after this many us without SYNC (0 off)
RPDO_TIMEOUT = 0x2011           # manufacturer: RPDO timeout after this many SYNCs without RPDO (0 off)
CSP_GAINS = 0x2012              # manufacturer: the drive's loops, motor side: 1 kp N*m/rad,
                                # 2 kd N*m*s/rad, 3 Tn s (csrc/dloop_cdef.h)
LINK_STATE = 0x2100             # manufacturer: 1 link position rad, 2 link-tip acceleration m/s^2

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064        # counts, motor side
VELOCITY_ACTUAL = 0x606C        # counts/s, motor side
TARGET_TORQUE = 0x6071          # per mille of rated torque
MAX_TORQUE = 0x6072             # per mille of rated torque
MOTOR_RATED_TORQUE = 0x6076     # mN*m
TORQUE_ACTUAL = 0x6077          # per mille of rated torque
TARGET_POSITION = 0x607A        # counts, motor side
ENCODER_RESOLUTION = 0x608F     # 1 encoder increments, 2 motor revolutions
GEAR_RATIO = 0x6091             # 1 motor revolutions, 2 shaft revolutions
VELOCITY_OFFSET = 0x60B1        # counts/s, motor side
TORQUE_OFFSET = 0x60B2          # per mille of rated torque
IP_DATA = 0x60C1                # 1: interpolation data record, counts, motor side
IP_PERIOD = 0x60C2              # 1 value, 2 index: period = value * 10^index s
TARGET_VELOCITY = 0x60FF        # counts/s, motor side
SUPPORTED_MODES = 0x6502


class Mode(IntEnum):
    IP = 7        # interpolated position (0x60C1:1 per SYNC, 0x60C2 period; drive's loops)
    CSP = 8       # cyclic synchronous position (drive closes the loop; torque offset 0x60B2)
    CSV = 9       # cyclic synchronous velocity (drive's velocity loop; offsets 0x60B1/0x60B2)
    CST = 10      # cyclic synchronous torque (servo-rt computes PID + feed-forward)


def mode_bit(mode: int) -> int:
    """The 0x6502 bit of a mode of operation (CiA 402: bit mode - 1 for modes 1..10)."""
    return 1 << (mode - 1)


#: the modes the simulated drive runs (servo_rt.drive; csrc/dloop_cdef.h)
SIMULATED_MODES = (Mode.IP, Mode.CSP, Mode.CSV, Mode.CST)
SUPPORTED_MODES_BITS = sum(mode_bit(m) for m in SIMULATED_MODES)
