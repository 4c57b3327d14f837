"""``udp_multicast`` that stays on this host unless told otherwise (SPEC 14, 17).

python-can's ``UdpMulticastBus`` binds ``0.0.0.0:PORT`` and joins its group on the default
interface: any host that can reach the machine can send it frames, even by unicast to the
machine's own address. :class:`BenchUdpMulticastBus` speaks the same wire format (msgpack'ed
``can.Message`` in one UDP datagram, so stock python-can tools on the same group and port
interoperate) but configures its sockets itself:

* the receiving socket is bound to the *group* address (``GROUP:PORT``, not ``0.0.0.0``), so a
  datagram sent to any unicast address of the machine never reaches it; it joins the group on
  one interface only (by default the loopback interface ``lo``, by index), sets
  ``IP_MULTICAST_ALL`` 0 (Linux: only groups this socket joined, on the interface it joined
  them) and, where the kernel allows, ``SO_BINDTODEVICE`` to that interface;
* the sending socket is bound to the interface's address (``127.0.0.1:ephemeral`` on
  loopback) and connected to ``GROUP:PORT``; ``IP_MULTICAST_IF`` is the interface,
  ``IP_MULTICAST_LOOP`` 1, TTL (IPv6: hop limit) 0 on loopback (never leaves the host) and 1
  on another interface (the local segment only). ``connect`` checks the route at open.
* frames this bus sent itself come back through the loopback; they are recognised by their
  source address (the sending socket's) and skipped (``receive_own_messages`` False, which
  python-can's own bus does not honour), counted in ``own_echo``.

Reaching other hosts is an explicit option: ``network_interface`` (``--can
udp_multicast:GROUP:PORT@eth0`` or ``@192.0.2.2``, see :mod:`bench.can.interfaces`).

``pace`` (None, or a function called before each datagram is read) lets a receiver bound how
fast the bus reads: :class:`bench.can.bridge.CanBridge` waits there once it has had a step's
worth of datagrams, so a flood of garbage stays in (and is dropped by) the kernel's buffer.

Every datagram is counted: ``datagrams`` = ``own_echo`` + ``undecodable`` + frames returned
by ``recv``; a datagram python-can cannot unpack is counted in ``undecodable`` and warned
about rate-limited (one warning a second, the rest counted), never raised to the caller.
Datagrams the kernel dropped because the receive buffer was full are read from the socket:
``SO_RXQ_OVFL`` (the drop count the kernel attaches to the next datagram) and, on Linux,
the ``drops`` column of ``/proc/net/udp`` (``/proc/net/udp6``) for this socket's inode, which
is current even when nothing arrives any more; :meth:`BenchUdpMulticastBus.kernel_drops`
returns the larger.

A loopback-only host needs no multicast route for this bus (``IP_MULTICAST_IF`` picks the
interface); stock python-can tools on the same host still need one (``ip route add
224.0.0.0/4 dev lo``, SPEC 10) because they join on the routed interface.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import select
import socket
import struct
import time
from typing import Any

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: interfaces by address cannot be looked up
    fcntl = None  # type: ignore[assignment]

import can
from can import BusABC, CanProtocol
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import is_msgpack_installed, unpack_message

from bench.can.ratelimit import RateLimitedLog

log = logging.getLogger("bench.can")

DEFAULT_GROUP = "239.74.163.2"
DEFAULT_PORT = 43113  # python-can's default
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
SO_BINDTODEVICE = getattr(socket, "SO_BINDTODEVICE", 25)
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)
IPV6_MULTICAST_ALL = getattr(socket, "IPV6_MULTICAST_ALL", 29)
SIOCGIFADDR = 0x8915
_TIMESPEC = struct.Struct("@ll")


def loopback_name() -> str:
    """The loopback interface's name (``lo`` on Linux, ``lo0`` on BSD/macOS)."""
    names = [n for _, n in socket.if_nameindex()]
    for n in ("lo", "lo0"):
        if n in names:
            return n
    raise can.CanInitializationError(f"no loopback interface among {names}")


def _ipv4_of(name: str) -> str | None:
    """The IPv4 address of interface ``name`` (SIOCGIFADDR), None when it has none."""
    if fcntl is None:
        return "127.0.0.1" if name == loopback_name() else None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            res = fcntl.ioctl(s.fileno(), SIOCGIFADDR, struct.pack("256s", name.encode()[:15]))
        except OSError:
            return None
    return socket.inet_ntoa(res[20:24])


def resolve_interface(spec: str | None, family: socket.AddressFamily) -> tuple[str, int, str]:
    """``(name, index, address)`` of the interface named or addressed by ``spec`` (None: loopback).
    ``address`` is the interface's address of ``family`` ('' for IPv6 other than loopback)."""
    if spec is None:
        name = loopback_name()
        return name, socket.if_nametoindex(name), "127.0.0.1" if family == socket.AF_INET else "::1"
    try:
        addr = ipaddress.ip_address(spec)
    except ValueError:
        addr = None
    if addr is None:
        try:
            index = socket.if_nametoindex(spec)
        except OSError:
            names = ", ".join(n for _, n in socket.if_nameindex())
            raise can.CanInitializationError(f"no network interface {spec!r} on this host (there are: {names})") from None
        if family == socket.AF_INET:
            ip = _ipv4_of(spec)
            if ip is None:
                raise can.CanInitializationError(f"network interface {spec!r} has no IPv4 address")
            return spec, index, ip
        return spec, index, "::1" if spec == loopback_name() else ""
    if addr.version != (4 if family == socket.AF_INET else 6):
        raise can.CanInitializationError(f"interface address {spec} is not of the group's IP version")
    if addr.version == 4:
        for index, name in socket.if_nameindex():
            if _ipv4_of(name) == str(addr):
                return name, index, str(addr)
        raise can.CanInitializationError(f"no network interface on this host has the address {spec}")
    raise can.CanInitializationError("an IPv6 group needs the interface by name (e.g. @eth0), not by address")


def socket_drops(sock: socket.socket) -> int | None:
    """The kernel's drop count for ``sock`` from /proc/net/udp[6] (Linux), None elsewhere."""
    try:
        inode = os.fstat(sock.fileno()).st_ino
    except OSError:
        return None
    path = "/proc/net/udp6" if sock.family == socket.AF_INET6 else "/proc/net/udp"
    try:
        with open(path) as fh:
            next(fh, None)
            for line in fh:
                cols = line.split()
                if len(cols) >= 13 and cols[9] == str(inode):
                    return int(cols[-1])
    except (OSError, ValueError):
        return None
    return None


def _try_option(s: socket.socket, level: int, opt: int, value: int) -> bool:
    try:
        s.setsockopt(level, opt, value)
        return True
    except OSError as exc:
        log.debug("socket option %d/%d not available here: %s", level, opt, exc)
        return False


class MulticastSockets:
    """The receiving and the sending socket of one bus (rules in the module docstring)."""

    def __init__(self, group: str, port: int, network_interface: str | None = None, hop_limit: int | None = None,
                 rcvbuf_bytes: int = 0, max_buffer: int = 4096) -> None:
        addr = ipaddress.ip_address(group)
        if not addr.is_multicast:
            raise can.CanInitializationError(f"{group} is not a multicast group")
        self.group, self.port, self.max_buffer = str(addr), int(port), max_buffer
        self.family = socket.AF_INET if addr.version == 4 else socket.AF_INET6
        self.ifname, self.ifindex, self.ifaddr = resolve_interface(network_interface, self.family)
        self.loopback = network_interface is None or self.ifname == loopback_name()
        self.hop_limit = int(hop_limit if hop_limit is not None else (0 if self.loopback else 1))
        self.bound_to_device = False
        self.rxq_ovfl = 0
        self._rx = self._tx = None
        try:
            self._rx = self._rx_socket(rcvbuf_bytes)
            self._tx = self._tx_socket()
        except OSError as exc:
            self.close()
            raise can.CanInitializationError(
                f"udp_multicast {self.group}:{self.port} on {self.ifname}: cannot open: {exc}") from exc
        self.tx_name = self._tx.getsockname()[:2]
        self._anc = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(4)
        self._timeout: float | None = None

    # ------------------------------------------------------------------ sockets
    def _rx_socket(self, rcvbuf_bytes: int) -> socket.socket:
        s = socket.socket(self.family, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            for opt in (SO_TIMESTAMPNS, SO_RXQ_OVFL):  # kernel time stamps, drop counts (Linux)
                _try_option(s, socket.SOL_SOCKET, opt, 1)
            if rcvbuf_bytes:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            try:  # Linux >= 5.7 allows it unprivileged; elsewhere the interface-bound join still holds
                s.setsockopt(socket.SOL_SOCKET, SO_BINDTODEVICE, self.ifname.encode())
                self.bound_to_device = True
            except (OSError, PermissionError) as exc:
                log.debug("SO_BINDTODEVICE %s not permitted (%s); relying on the interface-bound join", self.ifname, exc)
            grp = socket.inet_pton(self.family, self.group)
            if self.family == socket.AF_INET:
                _try_option(s, socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)  # Linux
                s.bind((self.group, self.port))
                mreqn = grp + socket.inet_aton(self.ifaddr) + struct.pack("@i", self.ifindex)
                s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreqn)
            else:
                _try_option(s, socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL, 0)  # Linux
                s.bind((self.group, self.port, 0, self.ifindex if ipaddress.ip_address(self.group).is_link_local else 0))
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, grp + struct.pack("@I", self.ifindex))
        except OSError:
            s.close()
            raise
        return s

    def _tx_socket(self) -> socket.socket:
        s = socket.socket(self.family, socket.SOCK_DGRAM)
        try:
            if self.family == socket.AF_INET:
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.hop_limit)
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                mreqn = socket.inet_aton("0.0.0.0") + socket.inet_aton(self.ifaddr) + struct.pack("@i", self.ifindex)
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, mreqn)
                s.bind((self.ifaddr, 0))
                s.connect((self.group, self.port))
            else:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, self.hop_limit)
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, self.ifindex)
                s.bind((self.ifaddr or "::", 0))
                s.connect((self.group, self.port, 0, 0))
        except OSError:
            s.close()
            raise
        return s

    @property
    def rx(self) -> socket.socket:
        return self._rx  # type: ignore[return-value]

    @property
    def tx(self) -> socket.socket:
        return self._tx  # type: ignore[return-value]

    # ------------------------------------------------------------------ I/O
    def send(self, data: bytes, timeout: float | None = None) -> None:
        if timeout != self._timeout:
            self._timeout = timeout
            self.tx.settimeout(timeout)
        try:
            if self.tx.send(data) < len(data):
                raise TimeoutError
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc

    def recv(self, timeout: float | None) -> tuple[bytes, Any, float] | None:
        """One datagram ``(data, sender, timestamp)`` or None when none arrived in ``timeout``."""
        try:
            ready, _, _ = select.select([self.rx], [], [], timeout)
        except (OSError, ValueError) as exc:
            raise can.CanOperationError(f"failed to wait for the UDP socket: {exc}") from exc
        if not ready:
            return None
        try:
            data, anc, _flags, sender = self.rx.recvmsg(self.max_buffer, self._anc, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as exc:
            raise can.CanOperationError(f"failed to receive from the UDP socket: {exc}") from exc
        ts = None
        for level, kind, payload in anc:
            if level != socket.SOL_SOCKET:
                continue
            if kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack(payload[:_TIMESPEC.size])
                ts = sec + nsec * 1e-9
            elif kind == SO_RXQ_OVFL and len(payload) >= 4:
                self.rxq_ovfl = max(self.rxq_ovfl, struct.unpack("@I", payload[:4])[0])
        if ts is None:
            ts = time.time()
        return data, sender, ts

    def kernel_drops(self) -> int:
        proc = socket_drops(self.rx) if self._rx is not None else None
        return max(self.rxq_ovfl, proc or 0)

    def fileno(self) -> int:
        return self.rx.fileno()

    def close(self) -> None:
        for s in (self._rx, self._tx):
            if s is not None:
                try:
                    s.close()
                except OSError as exc:  # pragma: no cover
                    log.error("could not close UDP socket: %s", exc)

    shutdown = close

    def describe(self) -> str:
        return (f"udp_multicast {self.group}:{self.port} on {self.ifname} ({'loopback only' if self.loopback else 'network'}"
                f", {'hop limit' if self.family == socket.AF_INET6 else 'TTL'} {self.hop_limit})")


class BenchUdpMulticastBus(UdpMulticastBus):
    """python-can ``udp_multicast`` with the bench's socket rules (module docstring)."""

    def __init__(self, channel: str = DEFAULT_GROUP, port: int = DEFAULT_PORT, network_interface: str | None = None,
                 hop_limit: int | None = None, receive_own_messages: bool = False, fd: bool = True,
                 rcvbuf_bytes: int = 4 << 20, warn_interval_s: float = 1.0, **kwargs: Any) -> None:
        is_msgpack_installed()
        if receive_own_messages:
            raise can.CanInterfaceNotImplementedError("receive_own_messages is not supported")
        BusABC.__init__(self, channel, **kwargs)
        self._multicast = MulticastSockets(channel, port, network_interface, hop_limit, rcvbuf_bytes)  # type: ignore[assignment]
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self.channel_info = self._multicast.describe()  # type: ignore[attr-defined]
        self.datagrams = 0
        self.own_echo = 0
        self.undecodable = 0
        self.fd_dropped = 0
        self.warnings = RateLimitedLog(log, warn_interval_s)
        self.pace: Any = None  # called before each datagram is read (the bridge's receive budget may wait there)

    @property
    def sockets(self) -> MulticastSockets:
        return self._multicast  # type: ignore[return-value]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.pace is not None:
            self.pace()
        result = self._multicast.recv(timeout)
        if not result:
            return None, False
        data, sender, timestamp = result
        self.datagrams += 1
        if tuple(sender[:2]) == tuple(self.sockets.tx_name):
            self.own_echo += 1
            return None, False
        try:
            msg = unpack_message(data, replace={"timestamp": timestamp}, check=True)
        except Exception as exc:  # noqa: BLE001 - garbage on the group is counted, never raised
            self.undecodable += 1
            self.warnings.warn("undecodable", "CAN: undecodable datagram of %d bytes from %s (%d so far): %s",
                               len(data), sender[0], self.undecodable, type(exc).__name__)
            return None, False
        if self._can_protocol is not CanProtocol.CAN_FD and msg.is_fd:
            self.fd_dropped += 1
            return None, False
        msg.channel = None
        return msg, False

    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped on the receiving socket (full buffer), see the module docstring."""
        return self.sockets.kernel_drops()

    def stats(self) -> dict[str, int]:
        return {"datagrams": self.datagrams, "own_echo": self.own_echo, "undecodable": self.undecodable,
                "fd_dropped": self.fd_dropped, "kernel_drops": self.kernel_drops()}


def socket_report(bus: BenchUdpMulticastBus) -> dict[str, Any]:
    """The sockets' addresses and options as the kernel reports them (what tests check)."""
    s = bus.sockets
    rx, tx = s.rx, s.tx
    if s.family == socket.AF_INET:
        ttl = tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)
        mc_if = socket.inet_ntoa(tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4))
        mc_all = rx.getsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL)
        loop = tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP)
    else:
        ttl = tx.getsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS)
        mc_if = tx.getsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF)
        mc_all = rx.getsockopt(socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL)
        loop = tx.getsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP)
    try:
        dev = rx.getsockopt(socket.SOL_SOCKET, SO_BINDTODEVICE, 16).split(b"\0", 1)[0].decode()
    except OSError as exc:
        dev = f"? ({errno.errorcode.get(exc.errno or 0, exc.errno)})"
    return {"rx_bound": rx.getsockname()[:2], "tx_bound": tx.getsockname()[:2], "tx_peer": tx.getpeername()[:2],
            "multicast_if": mc_if, "ttl": ttl, "multicast_loop": loop, "multicast_all": mc_all,
            "rx_device": dev, "interface": s.ifname, "loopback": s.loopback}
