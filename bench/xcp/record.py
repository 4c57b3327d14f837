"""The record of a run's calibration: the MDF4 channel group, run.json, and the replay.

Every change that reached the bench (``XcpSlave.calibration_log``: ``t_s`` the simulated time from
which the value acts, i.e. the end of the step after which it was applied, ``name`` the
characteristic, ``old``, ``new``, ``how`` the XCP command) goes

* into ``run.json`` as ``calibration`` (a list of those dicts, in order);
* into ``measurement.mf4`` as the channel group ``calibration``: master ``time_s`` and the channels
  ``calibration.parameter`` (the characteristic's number with a value-to-text conversion to its
  name), ``calibration.old`` and ``calibration.new``.

``bench run --replay-calibration RUN_DIR`` (:class:`Replay`) applies the same changes at the same
simulated times, through the same characteristic setters, so a fast run reproduces a live-tuned
one from its folder.

As run extensions (bench.run_extension): :class:`ReplayCalibration` (``--replay-calibration``)
and :class:`CalibrationRecord` (a run with ``--xcp`` or a replay: the record in run.json and the
MDF4).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench import config
from bench.config import ConfigError
from bench.daq.run_folder import read_run_json
from bench.loop import Task
from bench.run_extension import Opened, Report, RunContext, RunExtension
from bench.xcp.calibration import by_name, characteristics

GROUP = "calibration"


def write_mdf_group(path: Path | str, log: list[dict], names: list[str]) -> None:
    """Append the ``calibration`` channel group to an MDF4 file (rewritten in place)."""
    if not log:
        return
    from asammdf import MDF, Signal

    path = Path(path)
    t = np.array([e["t_s"] for e in log], dtype=float)
    index = np.array([names.index(e["name"]) for e in log], dtype=np.uint16)
    used = sorted(set(index.tolist()))
    conv = {f"val_{i}": float(k) for i, k in enumerate(used)}
    conv.update({f"text_{i}": names[k].encode() for i, k in enumerate(used)})
    sigs = [Signal(index, t, name="calibration.parameter", conversion=conv, comment="characteristic changed"),
            Signal(np.array([e["old"] for e in log], dtype=float), t, name="calibration.old", comment="value before"),
            Signal(np.array([e["new"] for e in log], dtype=float), t, name="calibration.new", comment="value after")]
    tmp = path.with_suffix(".cal.mf4")
    with MDF(path) as mdf:
        mdf.append(sigs, comment=GROUP, acq_name=GROUP)
        mdf.save(tmp, overwrite=True)
    tmp.replace(path)


def read_mdf_group(path: Path | str) -> list[dict]:
    """The calibration events of an MDF4 file (``t_s``, ``name``, ``old``, ``new``)."""
    from asammdf import MDF

    with MDF(path) as mdf:
        for gi, g in enumerate(mdf.groups):
            if g.channel_group.acq_name == GROUP or (g.channel_group.comment or "") == GROUP:
                par = mdf.get("calibration.parameter", group=gi, raw=False)
                old = mdf.get("calibration.old", group=gi)
                new = mdf.get("calibration.new", group=gi)
                return [{"t_s": float(t), "name": (n.decode() if isinstance(n, bytes) else str(n)),
                         "old": float(o), "new": float(v)}
                        for t, n, o, v in zip(par.timestamps, par.samples, old.samples, new.samples)]
    return []


def load_run_calibration(run_dir: Path | str) -> tuple[list[dict], dict]:
    """The calibration events a run folder's run.json recorded and the configuration they were made
    in (ConfigError when it has none); ``run_dir`` may also name the folder's run.json itself."""
    if Path(run_dir).name == "run.json" and Path(run_dir).is_file():  # (the folder's run.json named itself)
        run_dir = Path(run_dir).parent
    p = Path(run_dir) / "run.json"
    if not p.is_file():
        raise ConfigError(f"--replay-calibration {run_dir}: no run.json there (a bench run folder is expected)")

    try:
        doc = read_run_json(run_dir)
    except (OSError, ValueError) as e:  # (ValueError: not UTF-8, not JSON)
        raise ConfigError(f"--replay-calibration {run_dir}: its run.json is unreadable ({type(e).__name__}: {e}); "
                          "a bench run folder's run.json is expected") from None
    events = doc.get("calibration") if isinstance(doc, dict) else None
    if events is None:
        raise ConfigError(f"--replay-calibration {run_dir}: its run.json has no calibration record (a run with "
                          "--xcp records one)")
    good = isinstance(events, list) and isinstance(doc.get("configuration") or {}, dict)
    for e in events if good else ():
        good = good and isinstance(e, dict) and isinstance(e.get("name"), str) and all(
            isinstance(e.get(k), (int, float)) and not isinstance(e.get(k), bool) for k in ("t_s", "new"))
    if not good:
        raise ConfigError(f"--replay-calibration {run_dir}: its run.json's calibration record is not a list of "
                          "{t_s, name, old, new} entries, as a run with --xcp writes it")
    return list(events), dict(doc.get("configuration") or {})


def _flat(d: dict, prefix: str = "") -> dict:
    """Dotted keys -> values as run.json holds them (a non-finite float is its text there)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = repr(v) if isinstance(v, float) and not math.isfinite(v) else v
    return out


def check_same_configuration(recorded: dict, now: dict, dt_s: float, source: str) -> None:
    """ConfigError naming the keys where this run's parameters (or step) differ from the recorded
    run's: the recorded changes would not reproduce it."""
    a = _flat({k: v for k, v in recorded.items() if k != "run"})
    b = _flat({k: v for k, v in now.items() if k != "run"})
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    rec_dt = (recorded.get("run") or {}).get("dt_s")
    if rec_dt is not None and rec_dt != dt_s:
        diff.insert(0, f"--dt ({rec_dt:g} s recorded)")
    if diff:
        raise ConfigError(f"--replay-calibration {source}: this run's configuration differs from the recorded run's "
                          f"at {', '.join(diff[:6])}{' ...' if len(diff) > 6 else ''}; run the same experiment with "
                          "the same --set/--params/--dt as the recorded run (its run.json has them)")


def check_in_run(events: list[dict], dt_s: float, duration_s: float, source: str) -> None:
    """ConfigError naming the entries that this run cannot apply at their time: before its start
    (``t_s`` < 0, not finite) or after its end (``t_s`` beyond ``duration_s``: a later change the
    recording made, or a shorter ``--duration`` than the recording's). A replay applies every
    change at its own time or is refused; it never drops or moves one."""
    end = duration_s + 1e-6 * dt_s
    bad = [(i, e) for i, e in enumerate(events) if not 0.0 <= float(e["t_s"]) <= end]
    if not bad:
        return
    shown = ", ".join(f"#{i} {e['name']} at t = {float(e['t_s']):g} s "
                      + ("(before the start)" if float(e["t_s"]) < 0 else "(after the end)" if float(e["t_s"]) > end
                         else "(not a time)") for i, e in bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
    late = [float(e["t_s"]) for _, e in bad if float(e["t_s"]) > end and math.isfinite(float(e["t_s"]))]
    hint = (f"run for at least {max(late):g} s (--duration), or " if late else "") + \
        "remove those entries from the record (run.json's calibration list)"
    raise ConfigError(f"--replay-calibration {source}: {len(bad)} of {len(events)} recorded change(s) lie outside this "
                      f"run (0 .. {duration_s:g} s) and could not be applied at their time: {shown}; {hint}")


class Replay:
    """A loop task at the physics rate applying recorded changes at their times."""

    def __init__(self, bench, events: list[dict], dt_s: float, duration_s: float = math.inf,
                 source: str = "events") -> None:
        check_in_run(events, dt_s, duration_s, source)
        chars = by_name(bench)
        for e in events:
            if e["name"] not in chars:
                raise ConfigError(f"--replay-calibration: {e['name']!r} is not a characteristic of this bench "
                                  f"(it has {', '.join(sorted(chars))})")
            chars[e["name"]].check(e["new"])
        self.bench, self.chars = bench, chars
        self.events = sorted(events, key=lambda e: e["t_s"])
        self.i = 0
        self.tol = 1e-6 * dt_s
        self.calibration_log: list[dict] = []

    def on_step(self, t_s: float, values=None) -> None:
        ev = self.events
        while self.i < len(ev) and ev[self.i]["t_s"] <= t_s + self.tol:
            e = ev[self.i]
            c = self.chars[e["name"]]
            old = c.get(self.bench)
            c.set(self.bench, float(e["new"]))
            self.calibration_log.append({"t_s": float(t_s), "name": e["name"], "old": old, "new": float(e["new"]),
                                         "how": "replay"})
            self.i += 1


class ReplayCalibration(RunExtension):
    """``--replay-calibration RUN_DIR`` (or a list of events): checked before anything is written
    (the folder's record readable, this run's configuration and step the recorded one's, every
    characteristic known); a loop task at the physics rate applies the changes (:class:`Replay`)."""

    name = "replay_calibration"

    def __init__(self) -> None:
        self.replay: Replay | None = None

    def check(self, run: RunContext) -> None:
        source = run.config.replay_calibration
        if isinstance(source, list):
            events = source
        else:  # (a run folder with a readable run.json and its record, else a ConfigError)
            events, recorded = load_run_calibration(source)
            check_same_configuration(recorded, config.to_dict(run.params), run.dt_s, str(source))
        self.replay = Replay(run.bench, events, run.dt_s, duration_s=run.duration_s,
                             source="events" if isinstance(source, list) else str(source))

    def open(self, run: RunContext) -> Opened:
        source = run.config.replay_calibration
        run.run_record["replay_calibration"] = str(source) if not isinstance(source, list) else "events"
        return Opened(tasks=[Task("replay_calibration", run.dt_s, self.replay.on_step)], per_step=True)

    @property
    def calibration_log(self) -> list[dict]:
        return self.replay.calibration_log if self.replay is not None else []


class CalibrationRecord(RunExtension):
    """The calibration changes of a run (the XCP slave's, then the replayed ones) in run.json
    (``calibration``) and, once the DAQ files are closed, as the MDF4 channel group (an error
    writing it goes to ``sinks.xcp.mdf_error``; run.json still holds the record)."""

    name = "calibration"
    log: list[dict] = []  # the run's changes, once closed (the MF4's events read them: bench.can.mdf)

    def close(self, run: RunContext, outcome: str) -> Report | None:
        calibration = None
        for name in ("xcp", "replay_calibration"):
            ext = run.extension(name)
            if ext is not None:
                calibration = (calibration or []) + ext.calibration_log
        self.log = calibration or []
        if calibration is None:
            return None
        report = Report(run_json={"calibration": calibration})
        mf4 = run.run_dir / "measurement.mf4" if run.run_dir is not None else None
        if calibration and mf4 is not None and mf4.is_file():
            try:
                write_mdf_group(mf4, calibration, [c.name for c in characteristics(run.bench)])
            except Exception as exc:  # noqa: BLE001 - run.json still holds the record
                report.sinks["xcp"] = {"mdf_error": f"{type(exc).__name__}: {exc}"}
        return report
