"""``--can`` -> a python-can bus (SPEC 10, 14, 17).

Forms of ``--can`` (``INTERFACE[:CHANNEL][,KEY=VALUE...]``):

* any python-can interface with its channel: ``socketcan:vcan0``, ``pcan:PCAN_USBBUS1``,
  ``vector:0``, ``kvaser:0``, ``ixxat:0``, ``slcan:/dev/ttyACM0``, ``virtual:bench``; a channel
  of digits is passed as an integer; ``,KEY=VALUE`` adds bus keyword arguments
  (``socketcand:vcan0,host=127.0.0.1,port=29536``, ``pcan:PCAN_USBBUS1,fd=True``);
* ``virtual`` (in-process, channel ``bench``);
* ``udp_multicast[:GROUP[:PORT]]`` (between processes; group 239.74.163.2, port 43113 by
  default; IPv6 as ``udp_multicast:[ff15::1]:43113``): **on this host only** -- the sockets are
  bound and joined on the loopback interface with TTL 0 (:mod:`bench.can.udp`), so nothing
  from the network reaches the bench's command path. ``udp_multicast:GROUP:PORT@IFACE`` (an
  interface name such as ``eth0``, or its IPv4 address) joins and sends on that interface
  instead, with TTL 1 (``,hop_limit=N`` for more): other hosts on that segment can then send
  the bench commands, so use it only on a test-cell network you trust;
* ``python-can``: the interface, channel and options of python-can's own configuration
  (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` in the environment,
  then ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``; section ``[default]``).
  ``bench run --can`` without a value means this.

``--can-bitrate BIT_PER_S`` (1,000..1,000,000) sets the nominal bit rate of a hardware
interface; virtual and udp_multicast buses have no bit timing: there :func:`open_check` warns
(:class:`BitrateIgnored`, one line on stderr: the bit rate is ignored) and run.json records it as
ignored.

:func:`open_check` is what a command calls before it writes anything: it parses, opens the bus
once and closes it, and turns every failure (unknown interface, missing driver, no such
channel, no permission) into a :class:`bench.config.ConfigError` that names the interface, the
reason and what to do. A spec given on the command line is used as given (python-can's
configuration files are not merged into it: ``ignore_config``).
"""

from __future__ import annotations

import errno
import ipaddress
import re
import warnings
from dataclasses import dataclass, field
from typing import Any

from bench.config import ConfigError

DEFAULT_VIRTUAL_CHANNEL = "bench"
DEFAULT_MULTICAST_GROUP = "239.74.163.2"
DEFAULT_MULTICAST_PORT = 43113  # python-can's default
FROM_PYTHON_CAN_CONFIG = "python-can"
BITRATE_RANGE = (1_000, 1_000_000)
NO_BIT_TIMING = ("virtual", "udp_multicast")
FORMS = ("INTERFACE:CHANNEL (e.g. socketcan:vcan0, pcan:PCAN_USBBUS1, vector:0, kvaser:0, virtual:bench), "
         "udp_multicast[:GROUP[:PORT]][@IFACE] (loopback only unless @IFACE), or python-can (its own configuration)")
_HINTS = {
    "socketcan": "create a virtual one: sudo ip link add dev {ch} type vcan && sudo ip link set up {ch}",
    "pcan": "install PEAK's PCAN-Basic driver (libpcanbasic) and plug the adapter in",
    "vector": "the Vector XL driver library runs on Windows only",
    "kvaser": "install Kvaser CANlib (libcanlib) and plug the adapter in",
    "ixxat": "install the IXXAT VCI driver",
    "slcan": "pip install pyserial and give the serial port, e.g. slcan:/dev/ttyACM0",
    "gs_usb": "pip install pyusb",
}


class BitrateIgnored(UserWarning):
    """``--can-bitrate`` given for an interface that has no bit timing (virtual, udp_multicast)."""


def _valid_interfaces() -> frozenset[str]:
    from can.interfaces import VALID_INTERFACES

    return VALID_INTERFACES


def _bad(spec: object, why: str) -> ConfigError:
    return ConfigError(f"--can {spec!r}: {why}; use {FORMS}")


def _cast(v: str) -> Any:
    if re.fullmatch(r"[+-]?\d+", v):
        return int(v)
    if v in ("True", "true"):
        return True
    if v in ("False", "false"):
        return False
    try:
        return float(v)
    except ValueError:
        return v


def check_bitrate(bitrate: object) -> int | None:
    """``--can-bitrate``: None or an integer bit rate in BITRATE_RANGE; ConfigError otherwise."""
    if bitrate is None:
        return None
    try:
        value = int(str(bitrate).strip())
    except ValueError:
        raise ConfigError(f"--can-bitrate {bitrate!r}: not an integer bit rate in bit/s (e.g. 500000)") from None
    lo, hi = BITRATE_RANGE
    if not lo <= value <= hi:
        raise ConfigError(f"--can-bitrate {bitrate!r}: must be {lo:,}..{hi:,} bit/s (classic CAN; e.g. 500000)")
    return value


@dataclass(frozen=True)
class CanConfig:
    """A resolved ``--can``: what to open and how it was chosen."""

    spec: str
    interface: str
    channel: Any = None
    options: dict[str, Any] = field(default_factory=dict)
    bitrate: int | None = None
    network_interface: str | None = None  # udp_multicast: None = loopback only
    source: str = "--can"

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus`` (stock python-can; udp_multicast there is *not*
        loopback-bound: use :meth:`open_bus`)."""
        kw: dict[str, Any] = {"interface": self.interface, **self.options}
        if self.channel is not None:
            kw["channel"] = self.channel
        if self.bitrate is not None and self.interface not in NO_BIT_TIMING:
            kw["bitrate"] = self.bitrate
        return kw

    def open_bus(self, **extra: Any):
        """Open the bus: udp_multicast as :class:`bench.can.udp.BenchUdpMulticastBus`, every other
        interface through ``can.Bus(..., ignore_config=True)``. Raises python-can's errors."""
        import can

        if self.interface == "udp_multicast":
            from bench.can.udp import BenchUdpMulticastBus  # (python-can's UDP bus: not on a run without --can)

            kw = {k: v for k, v in self.options.items() if k in ("port", "hop_limit", "fd", "rcvbuf_bytes")}
            return BenchUdpMulticastBus(channel=self.channel, network_interface=self.network_interface, **kw, **extra)
        return can.Bus(ignore_config=True, **self.bus_kwargs())

    def describe(self) -> dict[str, Any]:
        """For run.json: what was opened."""
        d: dict[str, Any] = {"spec": self.spec, "interface": self.interface, "channel": self.channel,
                             "source": self.source}
        if self.options:
            d["options"] = {k: v for k, v in self.options.items()}
        if self.bitrate is not None:
            d["bitrate"] = self.bitrate if self.interface not in NO_BIT_TIMING else f"{self.bitrate} (ignored: no bit timing)"
        if self.interface == "udp_multicast":
            d["network_interface"] = self.network_interface or "loopback only"
        return d


def _options(spec: str, text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key) or not value.strip():
            raise _bad(spec, f"option {item!r} is not KEY=VALUE")
        if key in ("interface", "channel", "bustype", "bitrate"):
            raise _bad(spec, f"option {key!r} cannot be set this way (bitrate: --can-bitrate)")
        out[key] = _cast(value.strip())
    return out


def _check_options(spec: str, interface: str, options: dict[str, Any]) -> None:
    """An option the interface's python-can bus does not take is an error (its ``**kwargs`` would
    drop it silently). For the interfaces whose bus reads no other keyword (virtual, socketcan);
    the others read driver options from ``**kwargs``, so their buses check them when opened."""
    import inspect

    from can.interfaces import BACKENDS

    module, cls = BACKENDS[interface]
    try:
        bus = getattr(__import__(module, fromlist=[cls]), cls)
    except (ImportError, AttributeError):  # not on this platform: opening it says why
        return
    takes = [n for n, prm in inspect.signature(bus.__init__).parameters.items()
             if n not in ("self", "channel", "can_filters", "protocol")
             and prm.kind not in (prm.VAR_KEYWORD, prm.VAR_POSITIONAL)]
    unknown = sorted(set(options) - set(takes))
    if unknown:
        raise _bad(spec, f"{interface} takes no option {', '.join(unknown)} (its options: {', '.join(takes)})")


def _multicast(spec: str, rest: str, options: dict[str, Any], bitrate: int | None, source: str) -> CanConfig:
    rest, at, iface = rest.partition("@")
    if at and not re.fullmatch(r"[A-Za-z0-9_.:%-]{1,64}", iface):
        raise _bad(spec, f"@{iface!r} is not a network interface name or address (e.g. @eth0, @192.0.2.2)")
    group, port_s = rest or DEFAULT_MULTICAST_GROUP, ""
    if group.startswith("["):  # [IPv6]:PORT
        host, close, tail = group[1:].partition("]")
        if not close or (tail and not tail.startswith(":")):
            raise _bad(spec, f"{group!r}: write an IPv6 group as [GROUP]:PORT")
        group, port_s = host, tail[1:]
    elif group.count(":") == 1:  # GROUP:PORT
        group, _, port_s = group.partition(":")
    try:
        addr = ipaddress.ip_address(group)
    except ValueError:
        raise _bad(spec, f"{group!r} is not an IP address") from None
    if not addr.is_multicast:
        raise _bad(spec, f"{group} is not a multicast group (IPv4 224.0.0.0/4, IPv6 ff00::/8)")
    port = options.pop("port", DEFAULT_MULTICAST_PORT)
    if port_s:
        if not port_s.isdigit() or not 1 <= int(port_s) <= 65535:
            raise _bad(spec, f"port {port_s!r} must be 1..65535")
        port = int(port_s)
    if not isinstance(port, int) or not 1 <= port <= 65535:
        raise _bad(spec, f"port {port!r} must be 1..65535")
    hop = options.get("hop_limit")
    if hop is not None and (not isinstance(hop, int) or not 0 <= hop <= 255):
        raise _bad(spec, f"hop_limit {hop!r} must be 0..255")
    unknown = set(options) - {"hop_limit", "fd", "rcvbuf_bytes"}
    if unknown:
        raise _bad(spec, f"udp_multicast takes no option {', '.join(sorted(unknown))} (only hop_limit, fd, rcvbuf_bytes)")
    return CanConfig(spec, "udp_multicast", str(addr), {"port": port, **options}, bitrate, iface or None, source)


def parse_spec(spec: object, bitrate: object = None) -> CanConfig:
    """``--can`` and ``--can-bitrate`` -> :class:`CanConfig`; a bad spec is a ConfigError naming
    the allowed forms. Opens nothing (``FROM_PYTHON_CAN_CONFIG`` reads python-can's configuration)."""
    rate = check_bitrate(bitrate)
    if not isinstance(spec, str) or not spec.strip():
        raise _bad(spec, "empty interface")
    if any(c.isspace() or not c.isprintable() for c in spec.strip()):
        raise _bad(spec, "white space or control characters")
    spec = spec.strip()
    if spec == FROM_PYTHON_CAN_CONFIG:
        return _from_python_can(rate)
    head, _, opts = spec.partition(",")
    kind, _, rest = head.partition(":")
    if kind.startswith("udp_multicast@"):  # udp_multicast@IFACE: the default group on that interface
        kind, rest = "udp_multicast", kind[len("udp_multicast"):]
    options = _options(spec, opts)
    if kind == "virtual":
        channel = rest or DEFAULT_VIRTUAL_CHANNEL
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", channel):
            raise _bad(spec, f"virtual channel {channel!r} must be 1-64 letters, digits, '_', '.', '-'")
        _check_options(spec, "virtual", options)
        return CanConfig(spec, "virtual", channel, options, rate)
    if kind == "udp_multicast":
        return _multicast(spec, rest, options, rate, "--can")
    if kind == "socketcan":
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,15}", rest or ""):
            raise _bad(spec, "socketcan needs a network interface name, e.g. socketcan:vcan0")
        _check_options(spec, "socketcan", options)
        return CanConfig(spec, "socketcan", rest, options, rate)
    valid = _valid_interfaces()
    if kind not in valid:
        raise _bad(spec, f"unknown interface {kind!r} (python-can knows: {', '.join(sorted(valid))})")
    return CanConfig(spec, kind, _cast(rest) if rest else None, options, rate)


def _from_python_can(rate: int | None) -> CanConfig:
    import can

    try:
        named = any(src.get("interface") or src.get("bustype") for src in (
            can.rc, can.util.load_environment_config(), can.util.load_file_config()))
        cfg = dict(can.util.load_config()) if named else {}
    except Exception as exc:  # noqa: BLE001 - python-can's own configuration is bad
        raise ConfigError(f"--can {FROM_PYTHON_CAN_CONFIG}: python-can's configuration is not usable: {exc}") from None
    interface = cfg.pop("interface", None)
    if not interface:
        raise ConfigError(
            f"--can {FROM_PYTHON_CAN_CONFIG} (or --can without a value) uses python-can's configuration, but it names "
            "no interface: set CAN_INTERFACE and CAN_CHANNEL, or write [default] interface = ... channel = ... in "
            "~/.canrc (python-can's configuration files); or give --can INTERFACE:CHANNEL")
    channel = cfg.pop("channel", None)
    file_rate = cfg.pop("bitrate", None)
    rate = rate if rate is not None else check_bitrate(file_rate)
    source = "python-can configuration (environment / ~/.canrc)"
    if interface == "udp_multicast":
        iface = cfg.pop("network_interface", None)
        rest = str(channel or DEFAULT_MULTICAST_GROUP)
        rest = f"[{rest}]" if ":" in rest else rest
        if "port" in cfg:
            rest += f":{cfg.pop('port')}"
        if iface:
            rest += f"@{iface}"
        opts = {k: cfg[k] for k in ("hop_limit", "fd", "rcvbuf_bytes") if k in cfg}
        return _multicast(f"udp_multicast:{rest}", rest, opts, rate, source)
    if interface == "virtual" and channel is None:
        channel = DEFAULT_VIRTUAL_CHANNEL
    spec = f"{interface}:{channel}" if channel is not None else str(interface)
    return CanConfig(spec, str(interface), channel, cfg, rate, None, source)


def parse_interface(spec: str, bitrate: int | None = None) -> dict[str, Any]:
    """Bus kwargs for stock ``can.Bus(**kwargs)`` (kept for scripts; the bench itself opens
    buses with :func:`open_bus`, which keeps udp_multicast on loopback)."""
    return parse_spec(spec, bitrate).bus_kwargs()


def _explain(conf: CanConfig, exc: BaseException) -> str:
    ch = conf.channel
    why = f"{type(exc).__name__}: {str(exc).rstrip('.')}"
    cause = exc.__cause__ or exc.__context__
    if cause is not None and str(cause) not in str(exc):
        why += f" ({type(cause).__name__}: {cause})"
    hint = _HINTS.get(conf.interface, "")
    if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT and conf.interface == "socketcan":
        hint = "this kernel has no SocketCAN (address family AF_CAN); use virtual or udp_multicast here"
    elif isinstance(exc, OSError) and exc.errno == errno.ENODEV:
        hint = _HINTS.get(conf.interface, "").format(ch=ch) or "no such device"
    elif isinstance(exc, PermissionError):
        hint = "no permission to open it (a group such as 'dialout' or 'plugdev', or a udev rule)"
    hint = hint.format(ch=ch) if hint else "check the interface name, channel and driver"
    return f"--can {conf.spec!r}: cannot open {conf.interface} channel {ch!r}: {why}; {hint}"


def open_bus(spec: str | CanConfig, bitrate: object = None, **extra: Any):
    """Open the bus of a spec (or config); every failure is a ConfigError (see :func:`open_check`)."""
    conf = spec if isinstance(spec, CanConfig) else parse_spec(spec, bitrate)
    try:
        return conf.open_bus(**extra)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - drivers raise anything (OSError, NameError, CanError, ...)
        raise ConfigError(_explain(conf, exc)) from None


def open_check(spec: str | CanConfig | None, bitrate: object = None) -> CanConfig:
    """Before a run writes anything: parse ``--can``/``--can-bitrate``, open the bus once and
    close it. Returns the config to give :class:`bench.can.bridge.CanBridge`; ConfigError when
    the spec is bad or the interface cannot open. ``None`` means python-can's configuration."""
    conf = spec if isinstance(spec, CanConfig) else parse_spec(FROM_PYTHON_CAN_CONFIG if spec is None else spec, bitrate)
    if conf.bitrate is not None and conf.interface in NO_BIT_TIMING:
        warnings.warn(f"--can-bitrate {conf.bitrate} is ignored: {conf.interface} has no bit timing (it is not a CAN "
                      "controller); leave --can-bitrate out, or use a hardware interface", BitrateIgnored, stacklevel=2)
    bus = open_bus(conf)
    try:
        bus.shutdown()
    except Exception:  # noqa: BLE001,S110 - closing a probe bus must not fail the check
        pass
    return conf


def multicast_probe(group: str = DEFAULT_MULTICAST_GROUP, port: int | None = None, timeout_s: float = 1.0,
                    stock: bool = False, tx: str | None = None, rx: str | None = None) -> bool:
    """True when a frame sent on ``udp_multicast`` comes back to a second bus of this process.
    ``tx`` / ``rx``: "stock" (python-can's own UdpMulticastBus, which needs a multicast route) or
    "bench" (the bench's loopback bus); both default to "stock" with ``stock`` set, else "bench"."""
    import random

    import can

    port = port or random.randint(20000, 60000)

    def mk(kind: str):
        if kind == "stock":
            return can.Bus(interface="udp_multicast", channel=group, port=port, ignore_config=True)
        from bench.can.udp import BenchUdpMulticastBus  # (python-can's UDP bus: not on a run without --can)

        return BenchUdpMulticastBus(channel=group, port=port)

    default = "stock" if stock else "bench"
    try:
        with mk(rx or default) as r, mk(tx or default) as t:
            t.send(can.Message(arbitration_id=0x7FF, data=b"probe", is_extended_id=False))
            return r.recv(timeout_s) is not None
    except (OSError, can.CanError):
        return False


def _route_dev(ip: str, group: str) -> str | None:
    """The interface the kernel routes ``group`` through (``ip route get``), None if unknown."""
    import re
    import subprocess

    r = subprocess.run([ip, "route", "get", group], capture_output=True, text=True)
    m = re.search(r"\bdev (\S+)", r.stdout)
    return m.group(1) if r.returncode == 0 and m else None


def ensure_multicast_route(group: str = DEFAULT_MULTICAST_GROUP) -> str | None:
    """Make udp_multicast work on this host for stock python-can tools too (``can.logger``,
    a client using ``can.Bus``) and keep it on this host; None when it works, else the reason.

    The bench's own bus needs no route (it picks the loopback interface itself); python-can's
    sends and joins on the routed interface, so a stock tool on a host whose multicast follows the
    default route would put its frames on that network. Nothing stock is sent until the group is
    routed through ``lo``: when it is not and no multicast route exists, ``ip link set lo
    multicast on; ip route add 224.0.0.0/4 dev lo`` (SPEC 10) is tried (root only). Then a frame
    must come back stock to stock, stock to the bench and the bench to stock."""
    import shutil
    import subprocess

    ip = shutil.which("ip")
    if not ip:
        return "there is no 'ip' tool to check that udp_multicast to the group stays on lo"
    dev = _route_dev(ip, group)
    if dev != "lo":
        routes = subprocess.run([ip, "route", "show", "224.0.0.0/4"], capture_output=True, text=True).stdout
        if routes.strip():
            return (f"multicast to {group} is routed through {dev or 'an unknown interface'} ({routes.strip()}), "
                    "not lo: a stock python-can bus would send onto that network")
        for cmd in ([ip, "link", "set", "lo", "multicast", "on"], [ip, "route", "add", "224.0.0.0/4", "dev", "lo"]):
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                return (f"multicast to {group} is routed through {dev or 'an unknown interface'}, not lo, and "
                        f"`{' '.join(cmd[1:])}` failed: {r.stderr.strip()}")
        if _route_dev(ip, group) != "lo":
            return f"multicast to {group} is still not routed through lo after adding the route"
    pairs = (("stock", "stock"), ("stock", "bench"), ("bench", "stock"))
    failed = [f"{a} -> {b}" for a, b in pairs if not multicast_probe(group, tx=a, rx=b)]
    if not failed:
        return None
    return f"udp_multicast frames on {group} (routed through lo) do not come back: {', '.join(failed)}"


def enlarge_receive_buffer(bus: Any, size_bytes: int = 4 << 20) -> int:
    """Ask for a larger kernel receive buffer on a udp_multicast bus (absorbs scheduling gaps of
    the receiving process; capped by net.core.rmem_max). Returns the size granted (0: not a UDP bus)."""
    import socket

    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "rx", None) or getattr(mc, "_socket", None)
    if sock is None:
        return 0
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size_bytes)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return 0
