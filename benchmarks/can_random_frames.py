"""Random CAN frames against the bench's command receiver (SPEC 14, 17): how many get applied?

Random classic frames -- ids uniform in the command range 0x100..0x11F, 8 random payload bytes
(DLC 8) -- go through ``CanBridge.handle``, the bench's whole receive path per frame (E2E check
with the data ID in the CRC, plausibility, counter window and synchronisation, watchdog, request
edges), in two situations:

* ``fresh``: a bench no client has taken over (every id unsynchronised);
* ``client``: a client in control sends cyclic frames of every command id (as a CANoe
  interaction layer would: throttle, brake hold, signal generator, valve, run-control and fault
  keep-alives;
  one in ``--client-every`` frames), the random frames come in between; a random frame then
  needs only plausible values and the counter window of an id the client keeps synchronised;
* ``crc_right``: as ``client``, but every random frame has a correct CRC for its id (a sender
  that computes the E2E CRC over garbage): what the plausibility, counter and confirmation
  layers stop on their own.

It prints, per situation, how many random frames passed each layer (id and length, CRC,
plausibility, counter) and how many were *applied* (the acceptance rate; goal 0), the
expected number from the layer probabilities (the plausibility of each frame measured on
random payloads with the CRC forced right), and the machine. ``--via udp_multicast`` sends
the frames through a real loopback udp_multicast bus into an open bridge instead (slower; the
bus and the queue are then in the path too).

    python benchmarks/can_random_frames.py                  # 1e6 frames per situation
    python benchmarks/can_random_frames.py --frames 100000 --via udp_multicast
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import platform
import random
import sys
import time

import can

from bench.can import CanBridge, CommandSender, ThrottleSetpoint
from bench.can.commands import (
    BRAKE_HOLD,
    CONFIRMED_IDS,
    DATA_IDS,
    REASONS,
    CommandState,
    KeepAlive,
    SafeState,
    SignalGeneratorCommand,
    ValveCommand,
    command_crc,
    decode_command,
)
from bench.can.dbc import COMMAND_FRAMES, COMMAND_IDS, load_dbc

CLIENT = (ThrottleSetpoint(20.0), KeepAlive("cmd_brake"), SignalGeneratorCommand("sine", 0.25, 4.0, 15.85),
          ValveCommand(False, "rising", 0.5, True), KeepAlive("cmd_run_control"), KeepAlive("cmd_fault"))


def _as_received(cmd):
    """``cmd`` as the bench decodes it (values on the DBC's resolution)."""
    state = CommandState()
    return [decode_command(m, None, state) for m in CommandSender().frames(cmd)][-1]


CLIENT_RECEIVED = tuple(_as_received(c) for c in CLIENT)


def _random_frames(rng: random.Random, n: int, crc_right: bool = False):
    lo, hi = COMMAND_IDS.start, COMMAND_IDS.stop - 1
    for _ in range(n):
        fid, data = rng.randint(lo, hi), bytearray(rng.randbytes(8))
        if crc_right and fid in DATA_IDS:
            data[0:2] = command_crc(fid, data).to_bytes(2, "little")
        yield can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False, dlc=8)


def run(situation: str, n: int, seed: int, client_every: int, via: str) -> dict:
    rng = random.Random(seed)
    sender = CommandSender()
    legit = 0
    applied_random = 0
    applied_legit = 0
    spec = "virtual:random-frames" if via == "handle" else f"udp_multicast:239.74.163.2:{rng.randint(40000, 49999)}"
    bridge = CanBridge(spec)
    t0 = time.perf_counter()
    if via == "handle":
        t_s = 0.0
        for k, msg in enumerate(_random_frames(rng, n, situation == "crc_right")):
            t_s = k * 1e-4  # 10,000 frames per simulated second
            if situation != "fresh" and k % client_every == 0:
                for m in sender.frames(CLIENT[(k // client_every) % len(CLIENT)]):
                    applied_legit += len(bridge.handle(m, t_s))
                    legit += 1
            applied_random += sum(not isinstance(c, SafeState) for c in bridge.handle(msg, t_s))
            if bridge.watchdog.check(t_s):
                bridge._forget()
    else:
        from bench.can.interfaces import open_bus

        bridge.open()
        tx = open_bus(spec)
        try:
            k = 0
            for k, msg in enumerate(_random_frames(rng, n, situation == "crc_right")):
                if situation != "fresh" and k % client_every == 0:
                    for m in sender.frames(CLIENT[(k // client_every) % len(CLIENT)]):
                        tx.send(m)
                        legit += 1
                tx.send(msg)
                if k % 500 == 0:  # keep the queue short: poll as the loop would
                    applied = bridge.poll(k * 1e-4)
                    applied_legit += sum(c in CLIENT_RECEIVED for c in applied)
                    applied_random += sum(c not in CLIENT_RECEIVED and not isinstance(c, SafeState) for c in applied)
                    time.sleep(0)
            deadline = time.monotonic() + 10
            while bridge.stats()["polled"] < n + legit and time.monotonic() < deadline:
                time.sleep(0.01)
                applied = bridge.poll(k * 1e-4)
                applied_legit += sum(c in CLIENT_RECEIVED for c in applied)
                applied_random += sum(c not in CLIENT_RECEIVED and not isinstance(c, SafeState) for c in applied)
        finally:
            tx.shutdown()
            bridge.close()
    elapsed = time.perf_counter() - t0
    st = bridge.stats()
    st.update(situation=situation, frames=n, legit=legit, applied_random=applied_random, applied_legit=applied_legit,
              elapsed_s=elapsed)
    return st


def plausibility() -> dict[str, float]:
    """Per command frame: the fraction of random payloads that pass the plausibility checks,
    from the DBC (valid raw values of each signal / 2**length, times 2**-reserved bits; the
    fields are independent bits of a random payload). A brake frame in mode hold needs zero set
    points (~2**-40), a fault frame with action none fault code 0 (~2**-8 of its share); both are
    left out."""
    db = load_dbc()
    out = {}
    for fr in COMMAND_FRAMES:
        m = db.get_message_by_name(fr.name)
        p, used = 1.0, 0
        for sg in m.signals:
            used += sg.length
            if sg.name in ("crc16", "alive_counter"):
                continue
            lo_raw = -(2 ** (sg.length - 1)) if sg.is_signed else 0
            hi_raw = lo_raw + 2**sg.length - 1
            if sg.choices:
                valid = sum(1 for k in sg.choices if lo_raw <= int(k) <= hi_raw and
                            not (fr.name == "cmd_brake" and int(k) == BRAKE_HOLD) and
                            not (sg.name == "cmd_fault_action" and int(k) == 0))
            else:
                valid = min(hi_raw, math.floor(sg.maximum / sg.scale + 1e-9)) \
                    - max(lo_raw, math.ceil(sg.minimum / sg.scale - 1e-9)) + 1
            p *= valid / 2**sg.length
        out[fr.name] = p * 2.0 ** -(64 - used)
    return out


def _expected(situation: str, n: int, plaus: dict[str, float]) -> str:
    """The expected number of applied random frames from the layer probabilities."""
    c = 1.0 if situation == "crc_right" else 2.0**-16  # the CRC
    per = n / len(COMMAND_IDS) * c  # random frames of one id that pass the CRC
    window, same_values = 3 / 16, 2.0**-44  # counter 1..3 ahead; a confirmed frame repeating a random one
    confirmed = {fr.name for fr in COMMAND_FRAMES if fr.frame_id in CONFIRMED_IDS}
    k = {name: (same_values if name in confirmed else 1.0) for name in plaus}
    past = per * len(COMMAND_FRAMES)
    if situation == "fresh":  # a first plausible frame synchronises, a second one in the window applies
        applied = sum((per * p) ** 2 / 2 * window * k[name] for name, p in plaus.items())
        syncing = per * sum(plaus.values())
        return f"expected: {past:.2f} past the CRC, {syncing:.2e} also plausible (they only synchronise); applied {applied:.1e}"
    applied = sum(per * p * window * k[name] for name, p in plaus.items())  # next to the client's counters
    return f"expected: {past:,.2f} past the CRC; applied {applied:.1e}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=float, default=1e6, help="random frames per situation (default 1e6)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--client-every", type=int, default=20, help="client: one legit frame every N random frames")
    ap.add_argument("--via", choices=("handle", "udp_multicast"), default="handle")
    ap.add_argument("--situation", choices=("fresh", "client", "crc_right", "all"), default="all")
    ap.add_argument("--verbose", action="store_true", help="show the receiver's (rate-limited) warnings")
    a = ap.parse_args(argv)
    n = int(a.frames)
    if n <= 0 or a.client_every <= 0:
        ap.error("--frames and --client-every must be > 0")
    if not a.verbose:
        logging.getLogger("bench.can").setLevel(logging.ERROR)  # the rate-limited rejection warnings
    print(f"machine: {platform.node()} {platform.platform()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, python-can {can.__version__}")
    print(f"random frames: ids uniform in {COMMAND_IDS.start:#x}..{COMMAND_IDS.stop - 1:#x}, 8 random bytes, "
          f"seed {a.seed}, via {a.via}")
    plaus = plausibility()
    print("plausibility of a random payload: " + ", ".join(f"{k} {v:.1e}" for k, v in plaus.items()))
    worst = 0  # of the situations with random CRCs (crc_right is reported, not the goal)
    for situation in (("fresh", "client", "crc_right") if a.situation == "all" else (a.situation,)):
        st = run(situation, n, a.seed, a.client_every, a.via)
        rejected = {r: st[f"rx_rejected_{r}"] for r in REASONS}
        valid = st["synchronised"] + st["unconfirmed"] + st["accepted"] - st["legit"]  # random ones past the counter
        past_crc = valid + rejected["stale_counter"] + rejected["out_of_range"]
        past_plausibility = valid + rejected["stale_counter"]
        print(f"\n[{situation}] {st['frames']:,} random frames"
              + (f" + {st['legit']:,} client frames (applied {st['applied_legit']:,})" if st["legit"] else "")
              + f" in {st['elapsed_s']:.1f} s ({(st['frames'] + st['legit']) / st['elapsed_s']:,.0f} frames/s)")
        print(f"  verdicts: accepted {st['accepted']:,}, synchronised {st['synchronised']:,}, "
              f"unconfirmed {st['unconfirmed']:,}, "
              + ", ".join(f"{k} {v:,}" for k, v in rejected.items()))
        print(f"  random frames past id, length and CRC: {past_crc:,}; past plausibility too: {past_plausibility:,}")
        print(f"  APPLIED random frames: {st['applied_random']} of {st['frames']:,} "
              f"(acceptance rate {st['applied_random'] / st['frames']:.2e})")
        print(f"  {_expected(situation, n, plaus)}")
        if situation != "crc_right":
            worst = max(worst, st["applied_random"])
    return 0 if worst == 0 else 3


if __name__ == "__main__":
    sys.exit(main())
