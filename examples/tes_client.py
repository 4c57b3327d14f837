"""A TES test-cell client in its own process: takes control of a running bench over CAN.

Start the bench, then the client::

    bench run stationary --can udp_multicast:239.74.163.2 --speed realtime
    python examples/tes_client.py --duration 20
    python examples/tes_client.py --duration 20 --fault misfire:5:3 --fault can_silence:12:2

It waits for the bench's status frames, configures the TES valve trigger (edge, duration),
drives the throttle set point with a sine (``--mode setpoint``: ``cmd_throttle_setpoint_deg``
every ``--period-s``; ``--mode siggen``: one ``cmd_signal_generator`` command, then the
unchanged valve configuration as keep-alive), prints what it sees (engine speed, MAP, throttle,
valve, lambda, watchdog) twice a second, and finally releases control (``cmd_run_action =
release``). ``--fault NAME:START_S[:DURATION_S]`` (repeatable) switches a fault of
``bench.faults`` on at START_S seconds after taking control and releases it to the bench's own
schedule after DURATION_S (``cmd_fault``); ``--restart-on-stall`` sends ``cmd_run_action =
restart`` when the bench reports its engine stalled. Values the bench has none for (all bits
set, "not available": the lambda of a stalled engine) print as ``n/a``
(``bench.can.decode_status`` gives NaN).
Every frame carries its alive counter and E2E CRC-16 (``bench.can.CommandSender``); the first
frame of each id only synchronises the bench's counter, so one-shot commands go out with
``CommandSender.frames`` (synchronising frame + command). ``--can`` takes the bench's forms
(``bench.can.interfaces``): udp_multicast stays on this host unless ``@IFACE`` is given.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import can

from bench.can import (
    CommandSender,
    FaultCommand,
    RunControl,
    SignalGeneratorCommand,
    ThrottleSetpoint,
    ValveCommand,
    decode_status,
    load_dbc,
    open_bus,
)
from bench.config import ConfigError


def parse_fault(text: str) -> tuple[str, float, float]:
    """``NAME:START_S[:DURATION_S]`` -> (name, start, end); ConfigError naming what is wrong."""
    parts = text.split(":")
    try:
        if not 2 <= len(parts) <= 3:
            raise ValueError
        start = float(parts[1])
        duration = float(parts[2]) if len(parts) == 3 else math.inf
    except ValueError:
        raise ConfigError(f"--fault {text!r}: must be NAME:START_S[:DURATION_S], e.g. misfire:5:3") from None
    if not (math.isfinite(start) and start >= 0 and duration > 0):
        raise ConfigError(f"--fault {text!r}: START_S must be >= 0 and DURATION_S > 0")
    try:
        FaultCommand(parts[0])
    except ConfigError as exc:  # it names the faults there are
        raise ConfigError(f"--fault {text!r}: {exc}") from None
    return parts[0], start, start + duration


def _fmt(v: object, digits: int = 1) -> str:
    """A decoded value as the client prints it: rounded; NaN (all bits set) "n/a"; "?" not seen yet."""
    if isinstance(v, float):
        return "n/a" if v != v else f"{v:.{digits}f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--can", default="udp_multicast:239.74.163.2")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds in control")
    ap.add_argument("--mode", choices=("setpoint", "siggen"), default="setpoint")
    ap.add_argument("--frequency-Hz", dest="frequency_Hz", type=float, default=0.5)
    ap.add_argument("--amplitude-deg", dest="amplitude_deg", type=float, default=5.0)
    ap.add_argument("--offset-deg", dest="offset_deg", type=float, default=15.0)
    ap.add_argument("--edge", choices=("rising", "falling", "both"), default="rising")
    ap.add_argument("--valve-duration-s", dest="valve_duration_s", type=float, default=0.5)
    ap.add_argument("--period-s", dest="period_s", type=float, default=0.02, help="command period")
    ap.add_argument("--wait-s", dest="wait_s", type=float, default=10.0, help="how long to wait for the bench")
    ap.add_argument("--fault", action="append", default=[], metavar="NAME:START_S[:DURATION_S]",
                    help="switch a fault on START_S after taking control, back to its schedule after DURATION_S")
    ap.add_argument("--restart-on-stall", dest="restart_on_stall", action="store_true",
                    help="restart the engine by command when the bench reports it stalled")
    a = ap.parse_args(argv)
    try:
        faults = [parse_fault(f) for f in a.fault]
    except ConfigError as exc:
        print(f"tes_client: {exc}", file=sys.stderr)
        return 2

    dbc = load_dbc()
    sender = CommandSender(dbc)
    seen: dict[str, object] = {}
    frames = 0

    def drain(bus: can.BusABC, timeout: float) -> None:
        nonlocal frames
        msg = bus.recv(timeout)
        while msg is not None:
            try:
                seen.update(decode_status(msg, dbc))  # "not available" -> NaN
                frames += 1
            except (KeyError, ValueError):
                pass  # not a frame of the DBC (e.g. another client's command echo)
            msg = bus.recv(0)

    try:
        bus = open_bus(a.can)
    except ConfigError as exc:
        print(f"tes_client: {exc}", file=sys.stderr)
        return 2
    with bus:
        t_wait = time.monotonic()
        while "engine_speed_rpm" not in seen and time.monotonic() - t_wait < a.wait_s:
            drain(bus, 0.1)
        if "engine_speed_rpm" not in seen:
            print(f"no bench status frames on {a.can} within {a.wait_s} s", file=sys.stderr)
            return 1
        print(f"bench found on {a.can}: engine speed {seen['engine_speed_rpm']} rpm; taking control")
        valve = ValveCommand(open_now=False, edge=a.edge, duration_s=a.valve_duration_s, trigger_enabled=True)
        for m in sender.frames(valve):
            bus.send(m)
        if a.mode == "siggen":
            for m in sender.frames(SignalGeneratorCommand("sine", a.frequency_Hz, a.amplitude_deg, a.offset_deg)):
                bus.send(m)
        t0 = time.monotonic()
        due = t0
        next_print = t0
        faults_on: set[str] = set()
        last_restart = -math.inf
        try:
            while (now := time.monotonic()) - t0 < a.duration:
                for name, start, end in faults:
                    want = start <= now - t0 < end
                    if want != (name in faults_on):
                        for m in sender.frames(FaultCommand(name, "on" if want else "release")):
                            bus.send(m)
                        (faults_on.add if want else faults_on.discard)(name)
                        print(f"t={now - t0:6.2f} s  fault {name} {'on' if want else 'back to its schedule'}",
                              flush=True)
                if a.restart_on_stall and str(seen.get("engine_stalled")) == "stalled" and now - last_restart > 2.0:
                    for m in sender.frames(RunControl("restart")):
                        bus.send(m)
                    last_restart = now
                    print(f"t={now - t0:6.2f} s  engine stalled: restart sent", flush=True)
                if now >= due:
                    t = now - t0
                    if a.mode == "setpoint":
                        sp = a.offset_deg + a.amplitude_deg * math.sin(2 * math.pi * a.frequency_Hz * t)
                        bus.send(sender.message(ThrottleSetpoint(min(max(sp, 0.0), 90.0))))
                    else:
                        bus.send(sender.message(valve))  # keep-alive: unchanged configuration
                    due += a.period_s
                if now >= next_print:
                    g = seen.get
                    valve = (f"valve={_fmt(g('valve_command', '?'), 0)} pos={_fmt(g('valve_position', '?'), 2)} "
                             f"openings={_fmt(g('valve_openings', '?'), 0)}  " if "valve_position" in seen
                             else "valve: none (not a TES run)  " if seen else "")
                    print(f"t={now - t0:6.2f} s  speed={_fmt(g('engine_speed_rpm', '?'))} rpm  "
                          f"MAP={_fmt(g('engine_map_kPa', '?'))} kPa  "
                          f"throttle={_fmt(g('throttle_angle_deg', '?'))}/{_fmt(g('throttle_setpoint_deg', '?'))} deg  "
                          f"{valve}lambda={_fmt(g('engine_lambda', '?'), 3)}  "
                          f"watchdog={_fmt(g('can_watchdog_state', '?'), 0)} owner={_fmt(g('can_control_owner', '?'), 0)}",
                          flush=True)
                    next_print += 0.5
                drain(bus, max(0.0, min(due, next_print) - time.monotonic()))
        except KeyboardInterrupt:
            pass
        finally:
            if str(seen.get("can_watchdog_state")) == "tripped":
                sender.resync()  # the bench forgot our counters: synchronise again
            for name in sorted(faults_on):  # (releasing control would do it too)
                for m in sender.frames(FaultCommand(name, "release")):
                    bus.send(m)
            for m in sender.frames(RunControl("release")):
                bus.send(m)
            print("released control")
        rejected = {k[len("can_rx_rejected_"):]: v for k, v in seen.items() if k.startswith("can_rx_rejected_")}
        print(f"summary: {frames} status frames decoded; bench accepted {seen.get('can_rx_accepted', '?')} "
              f"commands; rejected {rejected}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
