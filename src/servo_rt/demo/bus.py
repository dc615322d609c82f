"""Which virtual CAN bus the demo can use on this machine, best first.

1. ``vcan0`` (SocketCAN) if the interface exists: the processes run in this namespace.
2. python-can ``udp_multicast`` inside a private network namespace made for the demo
   (``unshare --net``; loopback up, multicast on, 224.0.0.0/4 routed to ``lo``): needs root.
   Nothing sent there can leave the machine; the bus part of the demo is re-executed inside.
3. Nothing: the reason, and what to do about it.
"""
from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

UDP_GROUP = "239.74.163.2"   # python-can's DEFAULT_GROUP_IPv4 (loops back over lo)
SYS_NET = Path("/sys/class/net")

VCAN_HOWTO = ("sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && "
              "sudo ip link set up vcan0")


@dataclass(frozen=True)
class BusChoice:
    kind: str                 # "socketcan", "netns" or "none"
    interface: str | None
    channel: str | None
    description: str          # one line for the output
    missing: str = ""         # kind "none": what is missing, and how to get it

    @property
    def usable(self) -> bool:
        return self.kind != "none"


def vcan_state(name: str = "vcan0", sys_net: Path = SYS_NET) -> str | None:
    """None if the interface does not exist, else its operstate ("up", "unknown", "down")."""
    d = sys_net / name
    if not d.exists():
        return None
    try:
        return (d / "operstate").read_text().strip() or "unknown"
    except OSError:
        return "unknown"


def choose_bus(want: str = "auto", channel: str = "vcan0", *, sys_net: Path = SYS_NET,
               netns_check: Callable[[], str | None] | None = None) -> BusChoice:
    """The bus for ``--bus want`` (auto, vcan, netns). ``netns_check`` returns None if a private
    network namespace can be made, else the reason (default: servo_rt.bus.netns)."""
    if netns_check is None:
        from servo_rt.bus.netns import netns_available

        netns_check = netns_available
    reasons = []
    if want in ("auto", "vcan"):
        st = vcan_state(channel, sys_net)
        if st is not None and st != "down":
            return BusChoice("socketcan", "socketcan", channel,
                             f"SocketCAN {channel} (operstate {st})")
        if st == "down":
            reasons.append(f"{channel} exists but is down (sudo ip link set up {channel})")
        else:
            reasons.append(f"no {channel} interface ({VCAN_HOWTO})")
        if want == "vcan":
            return BusChoice("none", None, None, "no bus", "; ".join(reasons))
    if want in ("auto", "netns"):
        why = netns_check()
        if why is None:
            return BusChoice("netns", "udp_multicast", UDP_GROUP,
                             f"python-can udp_multicast {UDP_GROUP} inside a private network "
                             f"namespace (unshare --net, loopback only)")
        reasons.append(f"no private network namespace for udp_multicast: {why}")
    return BusChoice("none", None, None, "no bus", "; ".join(reasons))


def axis_config_for(text: str, interface: str, channel: str) -> str:
    """The daemon's TOML with ``[bus] interface/channel`` replaced (comments kept)."""
    m = re.search(r"^\[bus\][^\n]*\n(.*?)(?=^\[)", text, flags=re.DOTALL | re.MULTILINE)
    if m is None:
        raise ValueError("no [bus] table followed by another table in the axis configuration")
    body = m.group(1)
    new = body
    for key, value in (("interface", interface), ("channel", channel)):
        pat = re.compile(rf'^({key}\s*=\s*)"[^"]*"', flags=re.MULTILINE)
        if pat.search(new) is None:
            raise ValueError(f"[bus] has no {key} = \"...\" line")
        new = pat.sub(lambda mm, v=value: f'{mm.group(1)}"{v}"', new, count=1)
    return text[:m.start(1)] + new + text[m.end(1):]

