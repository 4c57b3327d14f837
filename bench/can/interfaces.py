"""``--can INTERFACE[:CHANNEL]`` -> python-can ``Bus`` keyword arguments (SPEC 10, 15).

Forms: ``virtual`` (in-process, channel ``bench``), ``virtual:CHANNEL``, ``udp_multicast``
(group 239.74.163.2), ``udp_multicast:GROUP`` or ``udp_multicast:GROUP:PORT`` (between
processes on one host), ``socketcan:CHANNEL`` (e.g. ``vcan0``; where the kernel has it).
"""

from __future__ import annotations

import ipaddress
import re
from typing import Any

from bench.config import ConfigError

DEFAULT_VIRTUAL_CHANNEL = "bench"
DEFAULT_MULTICAST_GROUP = "239.74.163.2"
DEFAULT_MULTICAST_PORT = 43113  # python-can's default
FORMS = "virtual, virtual:CHANNEL, udp_multicast[:GROUP[:PORT]] (e.g. udp_multicast:239.74.163.2), socketcan:CHANNEL"


def _bad(spec: str, why: str) -> ConfigError:
    return ConfigError(f"--can {spec!r}: {why}; use one of: {FORMS}")


def parse_interface(spec: str, bitrate: int | None = None) -> dict[str, Any]:
    """Bus kwargs for ``can.Bus(**kwargs)``; a bad spec is a ConfigError naming the allowed forms."""
    if not isinstance(spec, str) or not spec.strip():
        raise _bad(str(spec), "empty interface")
    kind, _, rest = spec.strip().partition(":")
    extra: dict[str, Any] = {"bitrate": bitrate} if bitrate else {}
    if kind == "virtual":
        channel = rest or DEFAULT_VIRTUAL_CHANNEL
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", channel):
            raise _bad(spec, f"virtual channel {channel!r} must be 1-64 letters, digits, '_', '.', '-'")
        return {"interface": "virtual", "channel": channel, **extra}
    if kind == "udp_multicast":
        group, port_s = rest or DEFAULT_MULTICAST_GROUP, ""
        if group.count(":") == 1 or (group.startswith("[") and "]:" in group):  # GROUP:PORT, [IPv6]:PORT
            group, _, port_s = group.rpartition(":")
        group = group.strip("[]")
        try:
            addr = ipaddress.ip_address(group)
        except ValueError:
            raise _bad(spec, f"{group!r} is not an IP address") from None
        if not addr.is_multicast:
            raise _bad(spec, f"{group} is not a multicast group (IPv4 224.0.0.0/4, IPv6 ff00::/8)")
        port = DEFAULT_MULTICAST_PORT
        if port_s:
            if not port_s.isdigit() or not 1 <= int(port_s) <= 65535:
                raise _bad(spec, f"port {port_s!r} must be 1..65535")
            port = int(port_s)
        return {"interface": "udp_multicast", "channel": str(addr), "port": port, **extra}
    if kind == "socketcan":
        if not re.fullmatch(r"[A-Za-z0-9_]{1,15}", rest or ""):
            raise _bad(spec, "socketcan needs a network interface name, e.g. socketcan:vcan0")
        return {"interface": "socketcan", "channel": rest, **extra}
    raise _bad(spec, f"unknown interface {kind!r}")


def multicast_probe(group: str = DEFAULT_MULTICAST_GROUP, port: int | None = None, timeout_s: float = 1.0) -> bool:
    """True when a frame sent on ``udp_multicast`` comes back to a second bus of this process."""
    import random

    import can

    port = port or random.randint(20000, 60000)
    try:
        with can.Bus(interface="udp_multicast", channel=group, port=port) as rx, \
                can.Bus(interface="udp_multicast", channel=group, port=port) as tx:
            tx.send(can.Message(arbitration_id=0x7FF, data=b"probe", is_extended_id=False))
            return rx.recv(timeout_s) is not None
    except (OSError, can.CanError):
        return False


def ensure_multicast_route(group: str = DEFAULT_MULTICAST_GROUP) -> str | None:
    """Make udp_multicast work on this host; None when it works, else the reason it cannot.

    A loopback-only host needs ``ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo``
    (SPEC 10); that is tried (root only) when the probe fails and no multicast route exists."""
    import shutil
    import subprocess

    if multicast_probe(group):
        return None
    ip = shutil.which("ip")
    if not ip:
        return "udp_multicast does not work here and there is no 'ip' tool to add a multicast route"
    routes = subprocess.run([ip, "route", "show", "224.0.0.0/4"], capture_output=True, text=True).stdout
    if not routes.strip():
        for cmd in ([ip, "link", "set", "lo", "multicast", "on"], [ip, "route", "add", "224.0.0.0/4", "dev", "lo"]):
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                return f"udp_multicast does not work and `{' '.join(cmd[1:])}` failed: {r.stderr.strip()}"
        if multicast_probe(group):
            return None
    return f"udp_multicast frames on {group} do not come back on this host (routes: {routes.strip() or 'none'})"


def enlarge_receive_buffer(bus: Any, size_bytes: int = 4 << 20) -> int:
    """Ask for a larger kernel receive buffer on a udp_multicast bus (absorbs scheduling gaps of
    the receiving process; capped by net.core.rmem_max). Returns the size granted (0: not a UDP bus)."""
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None:
        return 0
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size_bytes)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return 0
