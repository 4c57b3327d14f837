"""udp_multicast stays on this host by default (SPEC 14, 17) and every datagram is counted.

The bind is checked by what the kernel reports about the bench's sockets (their bound addresses
in /proc/net/udp and ``ss``, their multicast options), never by sending to a non-loopback
address: every datagram in these tests goes to 127.0.0.1 or to the group on the loopback."""

from __future__ import annotations

import logging
import math
import os
import random
import shutil
import socket
import struct
import subprocess
import time

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from bench.can import CanBridge, CommandSender, ThrottleSetpoint
from bench.can.interfaces import open_bus, open_check, parse_spec
from bench.can.udp import BenchUdpMulticastBus, socket_report
from bench.config import ConfigError

GROUP = "239.74.163.2"


def _port() -> int:
    return random.randint(30000, 39999)


def _udp_sockets_of_this_process() -> set[tuple[str, int]]:
    """(address, port) of every IPv4 UDP socket this process has open, from /proc/net/udp."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = set()
    with open("/proc/net/udp") as fh:
        next(fh)
        for line in fh:
            cols = line.split()
            if cols[9] in inodes:
                ip_hex, port_hex = cols[1].split(":")
                out.add((socket.inet_ntoa(struct.pack("<I", int(ip_hex, 16))), int(port_hex, 16)))
    return out


def _loopback_sender() -> socket.socket:
    """A plain UDP socket that sends to the group on the loopback interface only."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    return s


def _wait(cond, timeout_s: float = 5.0) -> None:
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout_s:
        time.sleep(0.005)


needs_proc = pytest.mark.skipif(not os.path.exists("/proc/net/udp"), reason="needs Linux /proc/net/udp")


@needs_proc
def test_the_bridge_binds_its_udp_sockets_to_the_group_and_loopback_only():
    port = _port()
    before = _udp_sockets_of_this_process()
    with CanBridge(f"udp_multicast:{GROUP}:{port}"):
        new = _udp_sockets_of_this_process() - before
    assert new, "the bridge opened no UDP socket"
    assert (GROUP, port) in new  # the receiving socket: bound to the group, not 0.0.0.0
    assert all(ip in (GROUP, "127.0.0.1") for ip, _ in new), new  # the sending socket: 127.0.0.1:ephemeral
    assert not any(ip == "0.0.0.0" for ip, _ in new)


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_ss_shows_no_wildcard_socket_on_the_bench_port():
    port = _port()
    with CanBridge(f"udp_multicast:{GROUP}:{port}"):
        out = subprocess.run(["ss", "-H", "-u", "-a", "-n", "-p"], capture_output=True, text=True, timeout=30).stdout
    mine = [line for line in out.splitlines() if f"pid={os.getpid()}," in line]
    local = {line.split()[3] for line in mine}  # ADDRESS[%DEVICE]:PORT
    assert local & {f"{GROUP}:{port}", f"{GROUP}%lo:{port}"}, local  # the group, on lo when SO_BINDTODEVICE held
    assert all(a.startswith((GROUP, "127.0.0.1")) for a in local), local
    assert not any(a.startswith(("0.0.0.0", "*", "[::]")) for a in local), local


def test_multicast_options_keep_traffic_on_the_loopback():
    with open_bus(f"udp_multicast:{GROUP}:{_port()}") as bus:
        r = socket_report(bus)
    assert r["interface"] == "lo" and r["loopback"]
    assert r["rx_bound"] == (GROUP, bus.sockets.port)
    assert r["tx_bound"][0] == "127.0.0.1" and r["tx_peer"] == (GROUP, bus.sockets.port)
    assert r["multicast_if"] == "127.0.0.1"  # IP_MULTICAST_IF: sent out of lo only
    assert r["ttl"] == 0  # never forwarded off this host
    assert r["multicast_all"] == 0  # only the group this socket joined, on lo
    assert r["multicast_loop"] == 1
    assert r["rx_device"] in ("lo", "") and (r["rx_device"] == "lo") == bus.sockets.bound_to_device


def test_unicast_datagrams_to_the_port_never_reach_the_bench():
    port = _port()
    snd = CommandSender()
    with CanBridge(f"udp_multicast:{GROUP}:{port}") as bridge:
        uni = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for m in snd.frames(ThrottleSetpoint(60.0)) * 5:  # valid command frames, by unicast to 127.0.0.1
            uni.sendto(pack_message(m), ("127.0.0.1", port))
        marker = can.Message(arbitration_id=0x7FF, data=b"marker", is_extended_id=False)
        _loopback_sender().sendto(pack_message(marker), (GROUP, port))  # then one to the group
        _wait(lambda: bridge.rx_pending >= 1)
        assert bridge.poll(0.0) == []
        st = bridge.stats()
    assert st["datagrams"] == 1 and st["rx_rejected_unknown_id"] == 1  # only the marker arrived
    assert st["accepted"] == 0 and st["synchronised"] == 0


def test_two_bench_buses_talk_over_the_loopback_and_skip_their_own_frames():
    port = _port()
    with open_bus(f"udp_multicast:{GROUP}:{port}") as a, open_bus(f"udp_multicast:{GROUP}:{port}") as b:
        for k in range(20):
            a.send(can.Message(arbitration_id=0x123, data=bytes([k] * 8), is_extended_id=False))
        got = []
        while (m := b.recv(1.0)) is not None and len(got) < 20:
            got.append(m)
        assert [m.data[0] for m in got] == list(range(20))
        assert a.recv(0.2) is None  # its own frames come back through lo and are skipped, counted
        assert a.stats()["own_echo"] == 20 and a.stats()["datagrams"] == 20


def test_an_explicit_interface_is_an_option_and_a_wrong_one_a_clear_error():
    conf = parse_spec(f"udp_multicast:{GROUP}:43113@eth0")
    assert conf.network_interface == "eth0" and conf.describe()["network_interface"] == "eth0"
    assert parse_spec(f"udp_multicast:{GROUP}").describe()["network_interface"] == "loopback only"
    assert parse_spec(f"udp_multicast:{GROUP}:43113@eth0,hop_limit=4").options["hop_limit"] == 4
    with open_bus(f"udp_multicast:{GROUP}:{_port()}@127.0.0.1") as bus:  # lo named by its address
        assert socket_report(bus)["interface"] == "lo"
    with pytest.raises(ConfigError, match="no network interface 'nosuchif0'"):
        open_check(f"udp_multicast:{GROUP}:{_port()}@nosuchif0")
    with pytest.raises(ConfigError, match="no network interface on this host has the address 198.51.100.7"):
        open_check(f"udp_multicast:{GROUP}:{_port()}@198.51.100.7")
    with pytest.raises(ConfigError, match="hop_limit"):
        parse_spec(f"udp_multicast:{GROUP}:43113@eth0,hop_limit=300")


def test_garbage_datagrams_are_all_counted_and_warned_about_rate_limited(caplog):
    caplog.set_level(logging.INFO, logger="bench.can")
    port = _port()
    rng = random.Random(11)
    tx = _loopback_sender()
    with CanBridge(f"udp_multicast:{GROUP}:{port}") as bridge:
        t0 = time.monotonic()
        for _ in range(500):
            tx.sendto(rng.randbytes(rng.randint(1, 300)), (GROUP, port))
        _wait(lambda: bridge.stats()["datagrams"] >= 500)
        elapsed = time.monotonic() - t0
        assert bridge.poll(0.0) == []
        st = bridge.stats()
    assert st["datagrams"] == 500 and st["undecodable"] == 500 and st["rx_dropped_kernel"] == 0
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING and "undecodable" in r.getMessage()]
    assert 1 <= len(warnings) <= 1 + math.ceil(elapsed / bridge.params.warn_interval_s), len(warnings)
    summary = [r.getMessage() for r in caplog.records if "CAN receive summary" in r.getMessage()]
    assert len(summary) == 1 and "500 undecodable" in summary[0] and "repeated warnings held back" in summary[0]


def test_every_datagram_is_counted_by_verdict():
    port = _port()
    snd = CommandSender()
    tx = _loopback_sender()
    rng = random.Random(5)
    with CanBridge(f"udp_multicast:{GROUP}:{port}", rx_frames_per_s=1e6) as bridge:  # (one poll takes all 21)
        for k in range(30):
            bridge.publish(k * 0.01, {"engine.speed_rpm": 2000.0})  # own status frames: echoed, skipped
        frames = snd.frames(ThrottleSetpoint(10.0)) + [snd.message(ThrottleSetpoint(11.0)) for _ in range(9)]
        bad = [can.Message(arbitration_id=0x101, data=rng.randbytes(8), is_extended_id=False) for _ in range(7)]
        status = [can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False) for _ in range(3)]
        for m in frames + bad + status:
            tx.sendto(pack_message(m), (GROUP, port))
        for _ in range(4):
            tx.sendto(b"\xc1garbage", (GROUP, port))
        n_out = bridge.tx_frames
        _wait(lambda: bridge.stats()["datagrams"] >= n_out + 10 + 7 + 3 + 4)
        applied = bridge.poll(0.3)
        st = bridge.stats()
    assert applied == [ThrottleSetpoint(10.0)] + [ThrottleSetpoint(11.0)] * 9
    assert st["own_echo"] == n_out > 0
    assert (st["accepted"], st["synchronised"], st["rx_ignored"], st["undecodable"]) == (10, 1, 3, 4)
    assert st["rx_rejected_bad_crc"] == 7
    rejected = sum(v for k, v in st.items() if k.startswith("rx_rejected_"))
    assert st["polled"] == st["rx_ignored"] + st["accepted"] + st["synchronised"] + st["unconfirmed"] + rejected
    assert st["datagrams"] == st["own_echo"] + st["undecodable"] + st["fd_dropped"] + st["rx_dropped"] \
        + st["polled"] + st["rx_pending"]


@needs_proc
def test_kernel_drops_are_read_from_the_socket():
    """A receiver too slow for the traffic: what the kernel dropped is reported exactly."""
    port = _port()
    bus = BenchUdpMulticastBus(channel=GROUP, port=port, rcvbuf_bytes=2048)  # a tiny receive buffer
    try:
        tx = _loopback_sender()
        payload = pack_message(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
        for _ in range(2000):  # nobody reads meanwhile
            tx.sendto(payload, (GROUP, port))
        got = 0
        while bus.recv(0.2) is not None:
            got += 1
        drops = bus.kernel_drops()
        assert drops > 0 and got + drops == 2000
        tx.sendto(payload, (GROUP, port))  # the kernel stamps its drop count on the next datagram
        assert bus.recv(1.0) is not None
        assert bus.sockets.rxq_ovfl == drops  # SO_RXQ_OVFL agrees with /proc/net/udp
    finally:
        bus.shutdown()
