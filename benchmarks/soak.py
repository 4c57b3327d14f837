"""Long runs keep flat memory (SPEC 8, 13): peak RSS over run length, and a real-time soak.

Every run is a fresh ``bench run`` subprocess; its peak RSS comes from ``os.wait4`` (the
kernel's ``ru_maxrss`` of that child alone), its speed from run.json's loop statistics.

1. **Length sweep, fast mode**: ``bench run stationary --duration D --rate R`` for several D
   at 20 Hz and at 1 kHz logging. Prints peak RSS, the spread between the shortest and the
   longest run (goal: within 10 %), wall time and the real-time factor (simulated / wall, whole
   process and loop only), the process's CPU time (user + system: less disturbed by other load
   on the machine than wall time), bytes written.
2. **Real-time soak**: ``--speed realtime --rate 1000`` with CAN (``udp_multicast`` on the
   loopback route only) and ``--rerun save``; RSS sampled from ``/proc/PID/status`` every few
   seconds (start / middle / end / peak), overruns, jitter, dropped sink items, CAN counters.

    python benchmarks/soak.py --short            # a quick check: ~2 min
    python benchmarks/soak.py                    # 20 Hz: 6 min, 1 h, 3 h; 1 kHz: 60 s, 600 s; soak 10 min
    python benchmarks/soak.py --sweep-only       # without the real-time soak
    python benchmarks/soak.py --soak-only --soak-s 600

CAN traffic stays on this machine: the soak uses ``udp_multicast`` only when the kernel routes
the group through ``lo`` (``ip route get GROUP``), else it runs without CAN and says so.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GROUP = "239.74.163.2"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.node()}: {cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, {platform.system()}"


def _rss_kb(pid: int) -> int | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def run_child(args: list[str], sample_s: float | None = None) -> dict:
    """Run ``bench run ARGS`` in a fresh process; its peak RSS (wait4), wall time, RSS samples."""
    cmd = [sys.executable, "-m", "bench.cli.__main__", "run", *args]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        samples: list[tuple[float, int]] = []
        while True:  # wait4, not poll: the child's own rusage (poll would reap it first)
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG if sample_s else 0)
            if pid:
                break
            rss = _rss_kb(proc.pid)
            if rss:
                samples.append((time.perf_counter() - t0, rss))
            time.sleep(sample_s or 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        log.seek(0)
        out = log.read().decode(errors="replace")
    return {"rc": proc.returncode, "wall_s": time.perf_counter() - t0, "peak_rss_mb": usage.ru_maxrss / 1024,
            "cpu_s": usage.ru_utime + usage.ru_stime,
            "output": out, "samples": samples}


def _folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file())


def sweep(rate_Hz: float, durations: list[float], root: Path) -> list[dict]:
    rows = []
    for d in durations:
        out = root / f"sweep-{rate_Hz:g}-{d:g}"
        r = run_child(["stationary", "--duration", f"{d:g}", "--rate", f"{rate_Hz:g}", "--out", str(out)])
        meta = json.loads((out / "run.json").read_text())
        loop = meta.get("loop") or {}
        row = {"rate_Hz": rate_Hz, "duration_s": d, "rc": r["rc"], "outcome": meta["outcome"],
               "peak_rss_mb": r["peak_rss_mb"], "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
               "loop_wall_s": loop.get("wall_time_s"),
               "bytes": _folder_bytes(out), "dropped": sum(s.get("dropped", 0) for s in meta["sinks"].values()
                                                          if isinstance(s, dict))}
        rows.append(row)
        print(f"  {rate_Hz:6g} Hz {d:8g} s: peak RSS {row['peak_rss_mb']:7.1f} MB, wall {row['wall_s']:7.1f} s "
              f"({d / row['wall_s']:6.1f}x real time; loop {d / max(row['loop_wall_s'] or 1e-9, 1e-9):6.1f}x), "
              f"CPU {row['cpu_s']:6.1f} s, "
              f"files {row['bytes'] / 1e6:8.1f} MB, dropped {row['dropped']}, {row['outcome']} (rc {row['rc']})",
              flush=True)
        shutil.rmtree(out, ignore_errors=True)
    peaks = [r["peak_rss_mb"] for r in rows]
    if len(peaks) > 1:
        spread = (max(peaks) - min(peaks)) / min(peaks) * 100
        print(f"  {rate_Hz:6g} Hz: peak RSS spread {spread:.1f} % between {durations[0]:g} s and {durations[-1]:g} s "
              f"(goal: within 10 %)", flush=True)
    return rows


def loopback_multicast(group: str) -> bool:
    ip = shutil.which("ip")
    if not ip:
        return False
    r = subprocess.run([ip, "route", "get", group], capture_output=True, text=True)
    return r.returncode == 0 and " dev lo " in f" {r.stdout} "


def soak(duration_s: float, root: Path, can: bool, rerun: bool) -> dict:
    out = root / "soak"
    args = ["stationary", "--speed", "realtime", "--duration", f"{duration_s:g}", "--rate", "1000", "--out", str(out)]
    if can:
        from bench.can.interfaces import ensure_multicast_route

        reason = ensure_multicast_route(GROUP)
        if reason is None and loopback_multicast(GROUP):
            args += ["--can", f"udp_multicast:{GROUP}:{random.randint(50001, 60000)}"]
        else:
            print(f"  soak: CAN off ({reason or 'the multicast group is not routed through lo'})")
            can = False
    if rerun:
        args += ["--rerun", "save"]
    print(f"  soak: bench run {' '.join(args)}", flush=True)
    r = run_child(args, sample_s=2.0)
    meta = json.loads((out / "run.json").read_text())
    loop = meta.get("loop") or {}
    s = r["samples"]
    rss = [kb / 1024 for _, kb in s]
    print(f"  soak {duration_s:g} s at 1 kHz logging, CAN {'on' if can else 'off'}, Rerun {'save' if rerun else 'off'}:"
          f" {meta['outcome']} (rc {r['rc']})")
    print(f"    overruns {loop.get('overruns')}, jitter p50 {loop.get('jitter_p50_us', 0):.0f} us, "
          f"p99 {loop.get('jitter_p99_us', 0):.0f} us, max {loop.get('jitter_max_us', 0):.0f} us")
    for name, st in (meta.get("sinks") or {}).items():
        if isinstance(st, dict) and "dropped" in st:
            print(f"    sink {name}: written {st.get('written')}, dropped {st.get('dropped')}, error {st.get('error')}")
        elif isinstance(st, dict):
            keys = {k: v for k, v in st.items() if not isinstance(v, (dict, list))}
            print(f"    {name}: {keys}")
    if rss:
        # after start-up (imports, compile cache, files opened): RSS at 20 % of the run and at the end,
        # and the growth rate between them
        t = [ts for ts, _ in s]
        i0 = next((i for i, ts in enumerate(t) if ts >= 0.2 * t[-1]), 0)
        rate = (rss[-1] - rss[i0]) / max(t[-1] - t[i0], 1e-9) * 60
        print(f"    RSS: {rss[i0]:.1f} MB at {t[i0]:.0f} s, {rss[-1]:.1f} MB at {t[-1]:.0f} s "
              f"({rate:+.2f} MB/min), peak {r['peak_rss_mb']:.1f} MB ({len(rss)} samples)")
    print(f"    files {_folder_bytes(out) / 1e6:.1f} MB", flush=True)
    shutil.rmtree(out, ignore_errors=True)
    return {"meta": meta, **r}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="a quick check (20 Hz: 60/360 s, 1 kHz: 10/60 s, soak 60 s)")
    ap.add_argument("--sweep-only", action="store_true")
    ap.add_argument("--soak-only", action="store_true")
    ap.add_argument("--soak-s", type=float, default=None, help="real-time soak length (default 600, --short 60)")
    ap.add_argument("--no-can", action="store_true")
    ap.add_argument("--no-rerun", action="store_true")
    ap.add_argument("--durations-20", default=None, help="comma-separated durations at 20 Hz")
    ap.add_argument("--durations-1k", default=None, help="comma-separated durations at 1 kHz")
    a = ap.parse_args(argv)
    d20 = [60.0, 360.0] if a.short else [360.0, 3600.0, 10800.0]
    d1k = [10.0, 60.0] if a.short else [60.0, 600.0]
    if a.durations_20:
        d20 = [float(x) for x in a.durations_20.split(",")]
    if a.durations_1k:
        d1k = [float(x) for x in a.durations_1k.split(",")]
    print(f"soak benchmark on {machine()}")
    root = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    try:
        run_child(["stationary", "--duration", "0.1", "--out", str(root / "warm")])  # compile cache
        if not a.soak_only:
            print("peak RSS over run length (fast mode, stationary):")
            sweep(20.0, d20, root)
            sweep(1000.0, d1k, root)
        if not a.sweep_only:
            soak(a.soak_s or (60.0 if a.short else 600.0), root, can=not a.no_can, rerun=not a.no_rerun)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
