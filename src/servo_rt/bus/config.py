"""Open any python-can interface from configuration.

``interface``, ``channel`` and ``bitrate`` come from our configuration; whatever it leaves
unset is taken from python-can's own sources (``can.rc``, the ``CAN_INTERFACE`` /
``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables, ``~/can.conf``, ``/etc/can.conf``,
``~/.canrc``), and if no interface is named anywhere, ``socketcan`` on Linux.

``udp_multicast`` sends IP multicast: :func:`open_bus` refuses it unless the process runs in
a network namespace with only a loopback interface (``unshare --net``), so that no frame
leaves the machine; ``allow_network=True`` lifts that for a deliberate multi-host setup.
"""
from __future__ import annotations

import platform
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from servo_rt.errors import InputError
from servo_rt.inputs import unknown_key

UDP_MULTICAST_GROUP = "239.74.163.2"   # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
_KNOWN_KEYS = {"interface", "channel", "bitrate", "options", "allow_network"}


def netns_is_private() -> bool:
    """True if this process sees no network interface but loopback (a private namespace)."""
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        return False
    return all(name == "lo" for name in names)


@dataclass(frozen=True)
class BusConfig:
    interface: str | None = None     # python-can interface name; None: python-can config / socketcan
    channel: str | int | None = None
    bitrate: int | None = None       # bit/s; None: python-can config, else 1_000_000 for load checks
    options: Mapping[str, Any] = field(default_factory=dict)  # passed to can.Bus as keywords
    allow_network: bool = False      # allow udp_multicast outside a private network namespace

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "bus") -> BusConfig:
        """Build from a TOML table; ``where`` prefixes key names in error messages."""
        unknown = sorted(set(data) - _KNOWN_KEYS)
        if unknown:
            raise unknown_key("", f"{where}.{unknown[0]}", _KNOWN_KEYS)
        interface = data.get("interface")
        if interface is not None and not isinstance(interface, str):
            raise InputError(f"{where}.interface: expected a string, got {interface!r}")
        if interface is not None and interface not in can.VALID_INTERFACES:
            raise InputError(
                f"{where}.interface: {interface!r} is not a python-can interface "
                f"(one of {sorted(can.VALID_INTERFACES)})"
            )
        channel = data.get("channel")
        if channel is not None and not isinstance(channel, (str, int)):
            raise InputError(f"{where}.channel: expected a string or integer, got {channel!r}")
        bitrate = data.get("bitrate")
        if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int)
                                    or not 1_000 <= bitrate <= 1_000_000):
            raise InputError(f"{where}.bitrate: {bitrate!r} must be an integer 1000..1000000 "
                             "bit/s")
        options = data.get("options", {})
        if not isinstance(options, Mapping):
            raise InputError(f"{where}.options: expected a table, got {options!r}")
        allow = data.get("allow_network", False)
        if not isinstance(allow, bool):
            raise InputError(f"{where}.allow_network: expected true or false, got {allow!r}")
        return cls(interface, channel, bitrate, dict(options), allow)

    def resolved(self) -> dict[str, Any]:
        """The keyword arguments for ``can.Bus`` after python-can's config sources."""
        given: dict[str, Any] = dict(self.options)
        if self.interface is not None:
            given["interface"] = self.interface
        if self.channel is not None:
            given["channel"] = self.channel
        if self.bitrate is not None:
            given["bitrate"] = self.bitrate
        try:
            return dict(can.util.load_config(config=given))
        except can.CanInterfaceNotImplementedError as exc:
            if "interface" in given:
                raise InputError(f"bus.interface: {exc}") from exc
        # no interface named by us or by any python-can source
        if platform.system() != "Linux":
            raise InputError("bus.interface: not set, and socketcan is only the default on Linux")
        given["interface"] = "socketcan"
        return dict(can.util.load_config(config=given))

    def effective_bitrate(self) -> int:
        """Bitrate for the bus-load check: configured, else python-can's, else 1 Mbit/s."""
        if self.bitrate is not None:
            return self.bitrate
        rate = self.resolved().get("bitrate")
        return int(rate) if rate else 1_000_000


def open_bus(config: BusConfig) -> can.BusABC:
    """Open the bus; :class:`InputError` names the problem if python-can cannot."""
    kwargs = config.resolved()
    interface = kwargs["interface"]
    if interface == "udp_multicast" and not config.allow_network and not netns_is_private():
        raise InputError(
            "bus.interface: udp_multicast outside a private network namespace would send "
            "multicast onto the network; run inside `unshare --net` (loopback only) or set "
            "bus.allow_network = true deliberately"
        )
    if interface in ("udp_multicast", "virtual"):
        kwargs.pop("bitrate", None)  # a software bus has no bitrate
    if interface == "udp_multicast":
        if kwargs.get("channel") is None:
            kwargs["channel"] = UDP_MULTICAST_GROUP
        kwargs.setdefault("fd", False)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
        raise InputError(
            f"bus: cannot open interface {interface!r} channel {kwargs.get('channel')!r}: {exc}"
        ) from exc
