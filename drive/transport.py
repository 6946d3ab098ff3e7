"""CAN buses for the drive adapter: python-can interfaces, plus UDP multicast confined to loopback.

``open_bus(interface, channel, bitrate)`` returns a python-can bus:

* ``virtual``: python-can's in-process virtual bus (every bus on the same channel name hears the
  others; nothing leaves the process);
* ``udp_multicast``: CAN frames in python-can's udp_multicast format (msgpack over IPv4 UDP
  multicast) between processes of this machine.  The bus here is confined to the loopback
  interface: it joins the group on 127.0.0.1 only, sends with ``IP_MULTICAST_IF = 127.0.0.1`` and
  TTL 0, does not receive what other interfaces deliver (``IP_MULTICAST_ALL = 0``) and drops any
  datagram whose sender is not a 127.0.0.0/8 address.  python-can's own udp_multicast bus joins
  on the default interface instead, which on a machine without a multicast route fails, and
  elsewhere puts the frames on the LAN.  The channel is ``GROUP[:PORT]``, e.g.
  ``239.74.163.2:43113`` (an IPv4 multicast address; IPv6 is not supported here);
* anything else (``socketcan``, ``pcan``, ``kvaser``, ``ixxat``, ``vector``, ...): handed to
  ``can.Bus(interface=..., channel=..., bitrate=...)`` unchanged.
"""

from __future__ import annotations

import ipaddress
import select
import socket
import sys
import time
from typing import Any, Optional

import can
from can.interfaces.udp_multicast.utils import is_msgpack_installed, pack_message, unpack_message

from .profile import DEFAULT_GROUP, DEFAULT_PORT

__all__ = ["open_bus", "LoopbackMulticastBus", "DEFAULT_GROUP", "DEFAULT_PORT", "parse_multicast_channel"]

_LOOPBACK = "127.0.0.1"
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux; not exported by Python's socket


def parse_multicast_channel(channel: str) -> tuple[str, int]:
    """``"GROUP[:PORT]"`` -> (group, port); ValueError naming the channel when it is not IPv4 multicast."""
    text = (channel or "").strip() or DEFAULT_GROUP
    if text.count(":") > 1:
        raise ValueError(f"udp_multicast channel {channel!r}: IPv6 is not supported here; expected an IPv4 "
                         f"multicast group such as {DEFAULT_GROUP}[:{DEFAULT_PORT}]")
    group, _, port_text = text.partition(":")
    try:
        port = int(port_text) if port_text else DEFAULT_PORT
    except ValueError:
        raise ValueError(f"udp_multicast channel {channel!r}: the port {port_text!r} is not an integer") from None
    if not 0 < port < 65536:
        raise ValueError(f"udp_multicast channel {channel!r}: port {port} is outside 1..65535")
    try:
        addr = ipaddress.IPv4Address(group)
    except ValueError:
        raise ValueError(f"udp_multicast channel {channel!r}: expected an IPv4 multicast group such as "
                         f"{DEFAULT_GROUP}[:{DEFAULT_PORT}]") from None
    if not addr.is_multicast:
        raise ValueError(f"udp_multicast channel {channel!r}: {group} is not a multicast address (224.0.0.0/4)")
    return group, port


class LoopbackMulticastBus(can.BusABC):
    """python-can's udp_multicast frame format, confined to the loopback interface (see module doc).

    Frames this bus sends are not received back (it sends from its own socket and drops datagrams
    from that socket's port), like a CAN controller without ``receive_own_messages``.
    """

    def __init__(self, channel: str = f"{DEFAULT_GROUP}:{DEFAULT_PORT}", **kwargs: Any) -> None:
        is_msgpack_installed()
        group, port = parse_multicast_channel(channel)
        self._group, self._port = group, port
        self.channel_info = f"udp_multicast {group}:{port} (loopback only)"
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            if sys.platform.startswith("linux"):
                rx.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
            rx.bind((group, port))  # only datagrams addressed to the group
            membership = socket.inet_aton(group) + socket.inet_aton(_LOOPBACK)
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(_LOOPBACK))
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            tx.bind((_LOOPBACK, 0))
        except OSError as exc:
            rx.close()
            tx.close()
            raise can.CanInitializationError(
                f"udp_multicast {group}:{port}: the loopback-only multicast socket could not be set up: {exc}") from exc
        self._rx, self._tx = rx, tx
        self._own_port = tx.getsockname()[1]
        self._dest = (group, port)
        super().__init__(channel, **kwargs)

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if end is None else max(0.0, end - time.monotonic())
            try:
                ready, _, _ = select.select([self._rx], [], [], remaining)
            except (OSError, ValueError) as exc:  # closed by shutdown()
                raise can.CanOperationError(f"udp_multicast: waiting for a datagram failed: {exc}") from exc
            if not ready:
                return None, False
            data, sender = self._rx.recvfrom(4096)
            stamp = time.time()
            if not sender[0].startswith("127.") or sender[1] == self._own_port:
                continue  # not from this machine, or our own frame coming back
            try:
                msg = unpack_message(data, replace={"timestamp": stamp}, check=True)
            except Exception:  # a stray datagram on the group: not a CAN frame
                continue
            return msg, False

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        try:
            self._tx.sendto(pack_message(msg), self._dest)
        except OSError as exc:
            raise can.CanOperationError(f"udp_multicast: sending failed: {exc}") from exc

    def shutdown(self) -> None:
        super().shutdown()
        for s in (self._rx, self._tx):
            try:
                s.close()
            except OSError:
                pass


def open_bus(interface: str, channel: str, bitrate: int | None = None) -> can.BusABC:
    """Open a python-can bus (see the module docstring for the interfaces).

    Raises
    ------
    can.CanError
        The interface cannot be opened (no such device, driver missing, ...).
    ValueError
        A udp_multicast channel that is not ``IPv4-multicast-group[:port]``.
    """
    interface = (interface or "").strip()
    if interface == "udp_multicast":
        return LoopbackMulticastBus(channel)
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if bitrate:
        kwargs["bitrate"] = int(bitrate)
    return can.Bus(**kwargs)


def _selftest() -> None:  # pragma: no cover - manual check: python -m gacpp.drive.transport
    a, b = open_bus("udp_multicast", DEFAULT_GROUP), open_bus("udp_multicast", DEFAULT_GROUP)
    a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
    print(b.recv(1.0), a.recv(0.1))
    a.shutdown()
    b.shutdown()


if __name__ == "__main__":  # pragma: no cover
    _selftest()
