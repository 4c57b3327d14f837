"""XCP transport layers of the bench's slave: XCP on Ethernet (UDP and TCP) and XCP on CAN.

UDP (ASAM XCP on Ethernet): every packet carries a 4-byte header, LEN (WORD, the packet's
length) and CTR (WORD, the sender's counter); one datagram may hold several packets. The slave
binds to 127.0.0.1 by default (SPEC 14: loopback unless another address is asked for; another
address needs ``allow_remote``, ``--xcp-allow-remote``, and is warned about) and answers each
packet to its sender; the session, and the DAQ packets, belong to the address and port the
session's CONNECT came from (:class:`bench.xcp.slave.XcpSlave`). MAX_CTO 255, MAX_DTO 1024. A
datagram that does not split into whole packets counts once in ``bad_frames`` (its whole packets
before the damage are handled). When the slave's per-step budget is spent the thread waits for
the next step before it reads on: a flood stays in the kernel's receive buffer, which drops
what does not fit (``kernel_drops``).

TCP (ASAM XCP on Ethernet, TCP/IP): the same header (LEN, CTR: WORDs, Intel) before every packet,
on a byte stream. ``--xcp tcp[:PORT]`` listens on 127.0.0.1 (another host needs
``allow_remote`` as for UDP); each accepted connection is a source (its peer's address and port),
so the session is bound to the connection its CONNECT came on, and a packet on another
connection is answered ERR_ACCESS_DENIED. At most ``TCP_MAX_CONNECTIONS`` connections at once (one
more is closed at once and counted); the master's connection closing ends its session (DAQ
stopped). A header whose LEN is 0 or over MAX_CTO loses the stream's framing: the connection is
closed and counted in ``bad_frames``. The same per-step input budget as UDP. The slave's packets
(responses and DAQ) go into a bounded send buffer per connection that is written without
blocking (the loop never waits on a master that does not read); DAQ packets that do not fit are
lost whole (counted by the slave as lost ODTs), never cut, so the framing holds.

CAN (ASAM XCP on CAN): one packet per frame, the master's commands on one identifier and the
slave's responses, events and DAQ packets on another (both in the bench's DBC as ``XCP_Master``
and ``XCP_Slave``); MAX_CTO = MAX_DTO = 8. The frames travel on the bus the CAN bridge
(``--can``) has open: ``CanXcp.on_frame`` takes the master's frames from the bridge's receive
path, and the slave's frames go out through the same python-can bus.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import select
import socket
import struct
import threading

from bench.can.udp import socket_drops
from bench.config import ConfigError

log = logging.getLogger("bench.xcp")

DEFAULT_UDP_PORT = 5555
UDP_MAX_CTO = 255
UDP_MAX_DTO = 1024
CAN_MAX = 8
TCP_MAX_CONNECTIONS = 4  # connections served at once (a master and a few probes)
TCP_SEND_BUFFER = 4 << 20  # bytes waiting for a slow master per connection (beyond: DAQ packets lost)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or a name) is this host's loopback (127.0.0.0/8, ::1, localhost)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host.lower() == "localhost"


def parse_spec(spec: str, allow_remote: bool = False) -> tuple[str, str, int]:
    """``--xcp udp[:PORT]``, ``udp:HOST:PORT``, ``tcp[:PORT]``, ``tcp:HOST:PORT`` or ``can`` ->
    (kind, host, port). A HOST other than loopback is a ConfigError unless ``allow_remote``
    (``--xcp-allow-remote``)."""
    parts = spec.split(":")
    kind = parts[0].strip().lower()
    if kind == "can":
        if len(parts) != 1:
            raise ConfigError(f"--xcp {spec!r}: 'can' takes no options (the CAN ids are in the DBC)")
        return "can", "", 0
    if kind not in ("udp", "tcp") or len(parts) > 3:
        raise ConfigError(f"--xcp {spec!r}: use udp[:PORT], udp:HOST:PORT, tcp[:PORT], tcp:HOST:PORT or can")
    host, port = "127.0.0.1", DEFAULT_UDP_PORT
    if len(parts) == 2:
        port = parts[1]
    elif len(parts) == 3:
        host, port = parts[1] or host, parts[2]
    try:
        port = int(port)
    except ValueError:
        raise ConfigError(f"--xcp {spec!r}: port {port!r} is not a number (1..65535, 0: any free port)") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"--xcp {spec!r}: port {port} outside 0..65535")
    if not is_loopback(host) and not allow_remote:
        raise ConfigError(f"--xcp {spec!r}: {host} is not the loopback address, so other hosts could measure and "
                          "calibrate this bench; give --xcp-allow-remote to bind there anyway (on a test-cell "
                          f"network you trust), or use {kind}:PORT (127.0.0.1)")
    return kind, host, port


class UdpXcp:
    """The slave on a UDP socket, served by a daemon thread."""

    def __init__(self, slave, host: str = "127.0.0.1", port: int = DEFAULT_UDP_PORT) -> None:
        self.slave = slave
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as e:
            self.sock.close()
            raise ConfigError(f"--xcp udp:{host}:{port}: cannot bind ({e.strerror or e}); choose another port") from None
        self.sock.settimeout(0.1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.address = self.sock.getsockname()
        if not is_loopback(self.address[0]):
            log.warning("XCP slave on udp %s:%d, not loopback: every host that reaches it can connect (the session "
                        "is bound to the first master; use --xcp-key to lock calibration)", *self.address[:2])
        self.ctr = 0
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="xcp-udp", daemon=True)
        self.datagrams_in = 0
        self.bad_frames = 0
        self._final_drops: int | None = 0
        slave.send_dto = self.send_packets
        slave.transport_drops = self.kernel_drops

    def start(self) -> None:
        self._thread.start()

    def _frame(self, packet: bytes) -> bytes:
        self.ctr = (self.ctr + 1) & 0xFFFF
        return struct.pack("<HH", len(packet), self.ctr) + packet

    @property
    def peer(self):
        """The session's master (DAQ packets go there), None while no master is connected."""
        return self.slave.master if self.slave.connected else None

    def send_packets(self, packets: list[bytes], peer=None) -> int:
        """Send packets to ``peer`` (default: the master), several per datagram up to MAX_DTO;
        returns how many were lost."""
        peer = peer or self.peer
        if peer is None:
            return len(packets)
        lost = 0
        with self._send_lock:
            buf, n = bytearray(), 0
            for p in packets:
                f = self._frame(p)
                if buf and len(buf) + len(f) > UDP_MAX_DTO + 4:
                    lost += self._sendto(bytes(buf), peer, n)
                    buf, n = bytearray(), 0
                buf += f
                n += 1
            if buf:
                lost += self._sendto(bytes(buf), peer, n)
        return lost

    def _sendto(self, data: bytes, peer, n: int) -> int:
        try:
            self.sock.sendto(data, peer)
            return 0
        except OSError as e:
            if e.errno not in (errno.ENOBUFS, errno.EAGAIN, errno.ECONNREFUSED, errno.EWOULDBLOCK):
                log.warning("XCP UDP send: %s", e)
            return n

    def _serve(self) -> None:
        while not self._stop.is_set():
            self.slave.wait_for_budget(0.05)
            try:
                data, peer = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            self.datagrams_in += 1
            off = 0
            while off + 4 <= len(data):
                length, _ctr = struct.unpack_from("<HH", data, off)
                if length == 0 or off + 4 + length > len(data):
                    break
                packet = data[off + 4:off + 4 + length]
                off += 4 + length
                if not self.slave.take_budget():
                    continue
                out = self.slave.handle(packet, peer)
                if out:
                    self.send_packets(out, peer)
            if off != len(data):  # a damaged datagram, counted once
                self.bad_frames += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        self._final_drops = socket_drops(self.sock) if self.sock.fileno() >= 0 else self._final_drops
        self.slave.close_sessions()
        self.sock.close()

    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped on the slave's socket (a full receive buffer)."""
        return (socket_drops(self.sock) if self.sock.fileno() >= 0 else self._final_drops) or 0

    def stats(self) -> dict:
        drops = self.kernel_drops()
        return {"transport": "udp", "address": f"{self.address[0]}:{self.address[1]}", "datagrams_in": self.datagrams_in,
                "bad_frames": self.bad_frames, "kernel_drops": drops}


class _Connection:
    """One accepted TCP connection: what arrived and is not yet a whole packet, what waits to go."""

    def __init__(self, sock: socket.socket, peer) -> None:
        self.sock = sock
        self.peer = peer
        self.inbox = bytearray()
        self.outbox = bytearray()
        self.ctr = 0


class TcpXcp:
    """The slave on a listening TCP socket, served by a daemon thread (the module docstring)."""

    def __init__(self, slave, host: str = "127.0.0.1", port: int = DEFAULT_UDP_PORT) -> None:
        self.slave = slave
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
            self.sock.listen(TCP_MAX_CONNECTIONS)
        except OSError as e:
            self.sock.close()
            raise ConfigError(f"--xcp tcp:{host}:{port}: cannot listen ({e.strerror or e}); choose another port") \
                from None
        self.address = self.sock.getsockname()
        if not is_loopback(self.address[0]):
            log.warning("XCP slave on tcp %s:%d, not loopback: every host that reaches it can connect (the session "
                        "is bound to the first master; use --xcp-key to lock calibration)", *self.address[:2])
        self.conns: dict[tuple, _Connection] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="xcp-tcp", daemon=True)
        self.connections_total = 0
        self.connections_refused = 0
        self.packets_in = 0
        self.bad_frames = 0
        self.packets_lost = 0
        slave.send_dto = self.send_packets

    def start(self) -> None:
        self._thread.start()

    def send_packets(self, packets: list[bytes], peer=None) -> int:
        """Frame ``packets`` for ``peer`` (default: the master) and write what the socket takes now;
        returns how many were lost (no such connection, or its send buffer full)."""
        peer = peer or (self.slave.master if self.slave.connected else None)
        with self._lock:
            c = self.conns.get(peer)
            if c is None:
                return len(packets)
            lost = 0
            for p in packets:
                if len(c.outbox) + 4 + len(p) > TCP_SEND_BUFFER:
                    lost += 1
                    continue
                c.ctr = (c.ctr + 1) & 0xFFFF
                c.outbox += struct.pack("<HH", len(p), c.ctr) + p
            self._flush(c)
            self.packets_lost += lost
            return lost

    def _flush(self, c: _Connection) -> None:
        try:
            while c.outbox:
                n = c.sock.send(c.outbox)
                del c.outbox[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:  # the peer went: the serve thread drops the connection
            c.outbox.clear()

    def _accept(self) -> None:
        try:
            sock, peer = self.sock.accept()
        except OSError:
            return
        if len(self.conns) >= TCP_MAX_CONNECTIONS:
            self.connections_refused += 1
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self.conns[peer] = _Connection(sock, peer)
        self.connections_total += 1

    def _drop(self, c: _Connection, how: str) -> None:
        with self._lock:
            self.conns.pop(c.peer, None)
        try:
            c.sock.close()
        except OSError:
            pass
        self.slave.end_session_of(c.peer, how)

    def _receive(self, c: _Connection) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c, "TCP connection closed")
            return
        c.inbox += data
        while len(c.inbox) >= 4:
            length = struct.unpack_from("<H", c.inbox, 0)[0]
            if not 1 <= length <= self.slave.max_cto:  # the stream's framing is lost
                self.bad_frames += 1
                self._drop(c, "bad TCP frame")
                return
            if len(c.inbox) < 4 + length:
                break
            packet = bytes(c.inbox[4:4 + length])
            del c.inbox[:4 + length]
            self.packets_in += 1
            if not self.slave.take_budget():
                continue
            out = self.slave.handle(packet, c.peer)
            if out:
                self.send_packets(out, c.peer)

    def _serve(self) -> None:
        while not self._stop.is_set():
            self.slave.wait_for_budget(0.05)
            with self._lock:
                conns = list(self.conns.values())
            try:
                readable, _, _ = select.select([self.sock, *(c.sock for c in conns)], [], [], 0.05)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            for c in conns:
                if c.outbox:
                    with self._lock:
                        self._flush(c)
                if c.sock in readable:
                    self._receive(c)
            if self.sock in readable:
                self._accept()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        self.slave.close_sessions()
        with self._lock:
            for c in self.conns.values():
                c.sock.close()
            self.conns.clear()
        self.sock.close()

    def stats(self) -> dict:
        return {"transport": "tcp", "address": f"{self.address[0]}:{self.address[1]}",
                "connections_total": self.connections_total, "connections_refused": self.connections_refused,
                "packets_in": self.packets_in, "bad_frames": self.bad_frames, "packets_lost": self.packets_lost}
