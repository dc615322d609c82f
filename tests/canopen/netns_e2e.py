"""End-to-end run inside a private network namespace (started by test_e2e_netns.py).

Runs the shared scenario (:mod:`servo_rt.drive.scenario`) over udp_multicast: starts
``servo-rt plant``, boots it (NMT reset, boot-up), configures it by SDO, starts it, brings it
to Operation enabled through the RPDO controlword, runs a CST move (constant torque for N
cycles, the opposite torque for N cycles: rest-to-rest), disables it and writes a JSON
summary. Not a test module itself (it opens udp_multicast: namespace only).
"""
from __future__ import annotations

import argparse
import sys

from servo_rt.bus import BusConfig, netns_is_private
from servo_rt.drive.scenario import CstMove, run_scenario

GROUP = "239.74.163.2"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--torque-permille", type=int, default=200)
    ap.add_argument("--half-cycles", type=int, default=400)
    args = ap.parse_args()
    assert netns_is_private(), "refusing udp_multicast outside a private network namespace"
    run_scenario(BusConfig("udp_multicast", GROUP), args.out,
                 CstMove(torque_permille=args.torque_permille, half_cycles=args.half_cycles))
    return 0


if __name__ == "__main__":
    sys.exit(main())
