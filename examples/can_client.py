"""A CAN client of the bench built from stock python-can and cantools only (no ``import bench``).

Start the bench, then the client::

    bench run stationary --can udp_multicast:239.74.163.2:43113 --speed realtime
    bench can dbc                         # prints where the shipped DBC is
    python examples/can_client.py --dbc PATH/bench.dbc --throttle-deg 40

It follows the rules of docs/can-client.md: every command frame carries the E2E protection of
AUTOSAR profile 5 (cantools.autosar's CRC with the frame's ``E2E_DataID`` from the DBC, and an
alive counter +1 per frame); the first frame of an id only synchronises; the throttle is sent
cyclically (the DBC's cycle time) so the command watchdog stays fed; at the end a synchronising
``none`` run-control frame and then ``release`` hand control back. It prints one JSON line: what
the bench's status frames said before and while the client held the throttle, and exits 0 when
the bench followed (throttle source ``can``, set point as sent), 1 otherwise.

Stock python-can's ``udp_multicast`` joins the group on the routed interface: on a host without
a multicast route on the loopback interface add one (``ip route add 224.0.0.0/4 dev lo``), or name
the bench's loopback-only bus, registered as a python-can interface: ``--interface
bench_udp_multicast`` (that needs the bench's distribution installed, not imported).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import can
import cantools
from cantools.autosar.end_to_end import compute_profile5_crc

COUNTER_MODULUS = 16  # the alive counter's 4 bits


class Sender:
    """Command frames with the E2E protection: a counter per id and the profile-5 CRC in bytes 0..1."""

    def __init__(self, db) -> None:
        self.db = db
        self.counter: dict[str, int] = {}

    def frame(self, name: str, **values: float) -> can.Message:
        msg = self.db.get_message_by_name(name)
        k = self.counter.get(name, 0)
        self.counter[name] = (k + 1) % COUNTER_MODULUS
        data = bytearray(msg.encode({"crc16": 0, "alive_counter": k, **values}, strict=True))
        data_id = msg.dbc.attributes["E2E_DataID"].value
        data[0:2] = compute_profile5_crc(bytes(data), data_id).to_bytes(2, "little")
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=bytes(data))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dbc", default=str(Path(__file__).resolve().parents[1] / "bench" / "can" / "bench.dbc"))
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface (default udp_multicast)")
    ap.add_argument("--channel", default="239.74.163.2", help="its channel (the multicast group)")
    ap.add_argument("--port", type=int, default=43113)
    ap.add_argument("--throttle-deg", type=float, default=40.0)
    ap.add_argument("--hold-s", type=float, default=2.0, help="how long to hold the throttle once the bench follows")
    ap.add_argument("--wait-s", type=float, default=180.0, help="how long to wait for the bench's first frame")
    args = ap.parse_args(argv)

    db = cantools.database.load_file(args.dbc)
    throttle_id = db.get_message_by_name("bench_throttle").frame_id
    health_id = db.get_message_by_name("bench_health").frame_id
    period_s = db.get_message_by_name("cmd_throttle").cycle_time / 1000.0
    sender = Sender(db)
    seen: dict[str, dict] = {}

    def status(bus, until: float) -> None:  # read status frames until the monotonic time `until`
        while time.monotonic() < until:
            m = bus.recv(timeout=max(0.0, min(0.01, until - time.monotonic())))
            if m is not None and m.arbitration_id in (throttle_id, health_id):
                d = db.decode_message(m.arbitration_id, m.data)
                seen["throttle" if m.arbitration_id == throttle_id else "health"] = {k: str(v) for k, v in d.items()}

    bus = can.Bus(interface=args.interface, channel=args.channel, port=args.port)
    out: dict = {}
    try:
        deadline = time.monotonic() + args.wait_s
        while "throttle" not in seen and time.monotonic() < deadline:  # the bench is there
            status(bus, time.monotonic() + 0.1)
        out["before"] = dict(seen)
        held_since = None
        end = time.monotonic() + 30.0
        while time.monotonic() < end:  # cyclic: the first frame synchronises, the next ones act
            bus.send(sender.frame("cmd_throttle", cmd_throttle_setpoint_deg=args.throttle_deg))
            status(bus, time.monotonic() + period_s)
            th = seen.get("throttle", {})
            following = th.get("throttle_source") == "can" and \
                abs(float(th.get("throttle_setpoint_deg", "nan")) - args.throttle_deg) < 0.02
            if following and held_since is None:
                held_since = time.monotonic()
                out["following"] = dict(seen)
            if held_since is not None and time.monotonic() - held_since > args.hold_s:
                break
        out["held"] = dict(seen)
        # take control back: a first run-control frame only synchronises, the second releases
        for action in ("none", "release"):
            bus.send(sender.frame("cmd_run_control", cmd_run_action=db.get_message_by_name("cmd_run_control")
                                  .get_signal_by_name("cmd_run_action").choice_to_number(action)))
            status(bus, time.monotonic() + 0.1)
        status(bus, time.monotonic() + 0.5)
        out["released"] = dict(seen)
    finally:
        bus.shutdown()
    print(json.dumps(out))
    return 0 if "following" in out else 1


if __name__ == "__main__":
    sys.exit(main())
