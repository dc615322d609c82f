"""python canopen's BaseNode402 (not our code) drives ``servo-rt plant --eds FILE`` inside a
private network namespace over udp_multicast (started by test_base402_eds_netns.py).

Boot (NMT reset, boot-up), 0x1006 and the PDOs configured through the library's PDO API
(synchronous TPDOs, or the EDS's event-driven ones with --event-tpdos; the target of the mode
in an RPDO), SYNC from the library, the CiA 402
walk to Operation enabled with the statusword after every step, one move in the position
mode the device's 0x6502 offers (CSP, else IP), held, then quick stop. Writes a JSON summary;
the test judges it. Not a test module (it opens udp_multicast: namespace only).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import canopen

from servo_rt.bus import netns_is_private
from servo_rt.drive.scenario import PlantProcess, plant_argv

GROUP = "239.74.163.2"
NODE = 3
PERIOD = 0.002            # s: SYNC period = 0x1006 = the drive's physics step


def walk(node: canopen.BaseNode402, states: list[str], log: list[Any]) -> None:
    for st in states:
        node.state = st
        node.check_statusword(5.0)
        log.append([st, node.statusword])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--eds", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--distance", type=int, default=40000, help="counts, motor side")
    ap.add_argument("--event-tpdos", action="store_true",
                    help="keep the EDS's TPDO mapping and transmission types (event-driven)")
    args = ap.parse_args()
    assert netns_is_private(), "refusing udp_multicast outside a private network namespace"
    out = Path(args.out)
    s: dict[str, Any] = {"phase": "start", "walk": []}
    argv = plant_argv("udp_multicast", GROUP, out / "drive.csv", NODE, args.config)
    extra = ["--cycle", os.environ["B402_CYCLE"]] if os.environ.get("B402_CYCLE") else []
    with PlantProcess([*argv, "--eds", args.eds, *extra], out / "plant.stderr") as plant:
        net = canopen.Network()
        # what a master on a CAN bus receives: the frames of others. udp_multicast loops a
        # process's own frames back, and the library takes its own event RPDOs for periodic
        # ones (PdoMap.period from their reception) and stops transmitting them.
        own = (0x000, 0x200, 0x300, 0x400, 0x500, 0x600)
        net.connect(interface="udp_multicast", channel=GROUP, can_filters=[
            {"can_id": base, "can_mask": 0x780} for base in range(0, 0x800, 0x80)
            if base not in own])
        try:
            run(net, args, s)
        except Exception as exc:  # noqa: BLE001 -- the summary says where it stopped
            s["error"] = repr(exc)
        finally:
            net.sync.stop()
            net.disconnect()
            s["plant_exit"] = plant.stop()
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    return 0


def run(net: canopen.Network, args: argparse.Namespace, s: dict[str, Any]) -> None:
    node = canopen.BaseNode402(NODE, args.eds)
    for name in ("TIMEOUT_SWITCH_OP_MODE", "TIMEOUT_SWITCH_STATE_FINAL",
                 "TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_CHECK_TPDO"):
        setattr(node, name, 5.0)             # a slow shared VM, not a faithfulness question
    net.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 3.0
    time.sleep(1.0)
    deadline = time.monotonic() + 30
    while True:                               # the plant process may still be starting
        node.nmt.send_command(0x81)
        try:
            node.nmt.wait_for_bootup(1.0)
            break
        except canopen.nmt.NmtError:
            if time.monotonic() > deadline:
                raise
    s["phase"] = "booted"
    s["device_type"] = node.sdo[0x1000].raw
    s["name"] = node.sdo[0x1008].raw
    s["supported_modes"] = node.sdo[0x6502].raw
    try:
        node.sdo.upload(0x2FFF, 0)
    except canopen.SdoAbortedError as exc:
        s["abort_missing"] = exc.code
    csp = bool(s["supported_modes"] & (1 << 7))
    mode = "CYCLIC SYNCHRONOUS POSITION" if csp else "INTERPOLATED POSITION"
    if not csp:
        try:
            node.sdo[0x6060].raw = 8
        except canopen.SdoAbortedError as exc:
            s["abort_csp"] = exc.code
        try:
            node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
        except TypeError:
            s["csp_refused_by_library"] = True
    node.sdo[0x1006].raw = int(PERIOD * 1e6)
    node.sdo[0x605A].raw = 6       # quick stop option: stop and stay in Quick stop active
    if 0x60C2 in node.sdo:
        node.sdo[0x60C2][1].raw = int(PERIOD * 1e3)      # ms
        node.sdo[0x60C2][2].raw = -3
    # PDOs: TPDO1 statusword + mode display, TPDO2 position, synchronous; RPDO1 controlword +
    # mode (as the EDS maps it), RPDO2 the position target
    node.pdo.read()
    if not args.event_tpdos:
        node.tpdo[1].clear()
        node.tpdo[1].add_variable(0x6041)
        node.tpdo[1].add_variable(0x6061)
        node.tpdo[2].clear()
        node.tpdo[2].add_variable(0x6064)
        for n in (1, 2):
            node.tpdo[n].trans_type = 1
            node.tpdo[n].enabled = True
        for n in range(3, len(node.tpdo) + 1):
            if n in node.tpdo.map:
                node.tpdo[n].enabled = False
    else:                       # event-driven, with an event timer as a refresh: the library
        for n in node.tpdo.map:  # takes TPDOs it received twice for periodic ones and waits
            node.tpdo[n].event_timer = 20                           # ms
    s["tpdo_types"] = [node.tpdo[n].trans_type for n in node.tpdo.map if node.tpdo[n].enabled]
    node.rpdo[2].clear()           # the statusword (ro) into an RPDO: the device refuses
    node.rpdo[2].add_variable(0x6041)
    node.rpdo[2].enabled = True
    try:
        node.rpdo[2].save()
    except canopen.SdoAbortedError as exc:
        s["abort_map_ro"] = exc.code
    node.rpdo[2].clear()
    if csp:
        node.rpdo[2].add_variable(0x607A)
    else:
        node.rpdo[2].add_variable(0x60C1, 1)
    node.rpdo[2].trans_type = 1
    node.rpdo[2].enabled = True
    node.tpdo.save()
    node.rpdo.save()
    node.setup_402_state_machine(read_pdos=False)
    s["phase"] = "configured"
    net.sync.start(PERIOD)
    node.nmt.state = "OPERATIONAL"
    time.sleep(0.2)
    node.check_statusword(5.0)
    s["walk"].append(["start", node.statusword])
    node.op_mode = mode
    s["op_mode"] = node.op_mode
    pos0 = node.tpdo_values[0x6064]
    node.rpdo[2][0].raw = pos0
    node.rpdo[2].start(PERIOD)
    cw_ip = 0x10 if not csp else 0
    walk(node, ["READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"], s["walk"])
    if cw_ip:
        node.controlword = 0x0F | cw_ip      # enable ip mode (bit 4)
        node.check_statusword(5.0)
        s["walk"].append(["ip enabled", node.statusword])
    s["phase"] = "enabled"
    # the move: a cosine profile over 1 s, one new set point per SYNC period
    target = pos0 + args.distance
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < 1.0:
        node.rpdo[2][0].raw = round(pos0 + args.distance * (1 - math.cos(math.pi * t)) / 2)
        node.rpdo[2].update()
        time.sleep(PERIOD)
    node.rpdo[2][0].raw = target
    node.rpdo[2].update()
    time.sleep(1.0)                           # hold
    node.check_statusword(5.0)
    s["target"] = target
    s["pos0"] = pos0
    s["final_position"] = node.tpdo_values[0x6064]
    s["final_statusword"] = node.statusword
    s["phase"] = "moved"
    walk(node, ["QUICK STOP ACTIVE", "SWITCH ON DISABLED"], s["walk"])
    node.rpdo[2].stop()
    s["phase"] = "done"


if __name__ == "__main__":
    sys.exit(main())
