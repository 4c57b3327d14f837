"""The E2E CRC of a command frame: the bench's table-driven CRC-16 against cantools' AUTOSAR
profile 5 (``cantools.autosar.end_to_end.compute_profile5_crc``), per frame, on this machine.

    python benchmarks/crc_profile5.py [N]

Prints the microseconds per frame of each and whether they agree on every frame measured.
"""

from __future__ import annotations

import random
import sys
import time

from cantools.autosar.end_to_end import compute_profile5_crc

from bench.can.commands import DATA_IDS, command_crc


def main(n: int = 20000) -> None:
    r = random.Random(1)
    frames = [(fid, bytes(r.getrandbits(8) for _ in range(8))) for fid in r.choices(list(DATA_IDS), k=n)]
    t0 = time.perf_counter()
    ours = [command_crc(fid, d) for fid, d in frames]
    t1 = time.perf_counter()
    theirs = [compute_profile5_crc(d, DATA_IDS[fid]) for fid, d in frames]
    t2 = time.perf_counter()
    print(f"{n} frames: bench command_crc {(t1 - t0) / n * 1e6:.2f} us/frame, cantools compute_profile5_crc "
          f"{(t2 - t1) / n * 1e6:.2f} us/frame, ratio {(t2 - t1) / (t1 - t0):.1f}; agree on all: {ours == theirs}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20000)
