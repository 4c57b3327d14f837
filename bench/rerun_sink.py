"""Rerun output (SPEC 11): the live/recorded sink, ``write_rrd`` for offline logs, read-back.

The only module of ``bench`` that imports ``rerun``.

* Every signal is a scalar series at its entity path (``engine.speed_rpm`` ->
  ``engine/speed_rpm``) on the ``sim_time`` timeline (seconds since the run's start).
* Samples are buffered and sent as one ``send_columns`` batch per entity (a per-sample
  ``rr.log`` costs ~60 us); a batch goes out when it spans ``batch_s`` of simulated time
  and ``min_wall_s`` of wall time have passed (so fast mode sends big batches), or when it
  holds ``max_rows`` samples.
* A blueprint (``bench.signals.PANELS``) travels in the recording: throttle / pressure /
  torque, speed, lambda with a lambda = 1 line (``reference/lambda_one``), fuel, valve and
  bag, analyser gases, and the speed-torque loop of Fig. 6.1 as a 2-D view of
  ``plots/speed_torque_loop`` (points x = engine speed in rpm, y = torque in Nm; Rerun's
  2-D views draw y downwards, so the loop appears mirrored there; the PNG shows it upright).
  Signals a run does not have are absent, and so are their views.
* Each sink has its own ``RecordingStream`` (never the global one) with a recording id.

Headless facts (rerun-sdk 0.41): a viewer is never spawned; ``connect_grpc`` to a port where
nothing listens blocks ~5 s and then again at disconnect, so the URL is probed first (0.5 s
TCP connect) and an unreachable viewer is reported (``status``, ``run.meta["rerun"]``, a
warning) while the run carries on, saving ``run.rrd`` in the run folder instead.
The SDK's logging path sends no usage analytics and writes nothing to the home folder
(checked: no ``~/.config/rerun`` appears); the viewer/server CLI does, see ``bench serve``.
"""

from __future__ import annotations

import errno
import logging
import math
import os
from array import array
import socket
import time
import uuid
from pathlib import Path
from typing import Mapping
from urllib.parse import urlparse

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from bench.config import ConfigError
from bench.numerics.downsample import minmax, minmax_indices
from bench.run_extension import Opened, RunContext, RunExtension
from bench.signals import BY_NAME, LAMBDA_SIGNALS, LOOP_SPEED, loop_torque, present_panels
from bench.sinks import RunInfo

log = logging.getLogger("bench.rerun")

TIMELINE = "sim_time"
LOOP_ENTITY = "plots/speed_torque_loop"
LAMBDA_ONE_ENTITY = "reference/lambda_one"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")
PREFIX_COLORS = {"a": (31, 119, 180), "b": (255, 127, 14)}
# the loop's counters that a block of samples (fast mode, no deadlines) carries as 0
BLOCK_ZEROS = ("loop.jitter_us", "loop.overruns")


def entity_path(name: str, prefix: str = "") -> str:
    p = BY_NAME[name].entity_path if name in BY_NAME else name.replace(".", "/")
    return f"{prefix}/{p}" if prefix else p


def parse_mode(text: str) -> str:
    """``save``, ``off`` or a viewer URL (``rerun+http://127.0.0.1:9876/proxy``); else ConfigError."""
    if text in ("save", "off"):
        return text
    u = urlparse(text)
    if u.scheme in URL_SCHEMES and u.hostname:
        try:
            u.port
        except ValueError:
            raise ConfigError(f"--rerun {text}: bad port in the URL") from None
        return text
    raise ConfigError(f"--rerun {text!r}: use save, off or a viewer URL like {DEFAULT_URL} "
                      f"(scheme one of {', '.join(URL_SCHEMES)})")


def viewer_reachable(url: str, timeout_s: float = 0.5) -> tuple[bool, str]:
    """TCP-probe the viewer's gRPC port; (reachable, reason)."""
    u = urlparse(url)
    host, port = u.hostname or "127.0.0.1", u.port or (443 if u.scheme == "rerun+https" else 9876)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True, f"connected to {url}"
    except OSError as e:
        return False, f"viewer unreachable at {url} ({e.strerror or type(e).__name__})"


# ---------------------------------------------------------------- blueprint


def build_blueprint(channels, prefixes: tuple[str, ...] = ("",), events: bool = False) -> rrb.Blueprint:
    """The bench layout for the signals in ``channels`` (entities under each prefix)."""
    chans = list(channels)

    def paths(sigs):
        return [("/" + entity_path(s, p)) for p in prefixes for s in sigs]

    cells = []
    for title, views in present_panels(chans):
        vs = []
        for name, sigs in views:
            contents = paths(sigs)
            if any(s in LAMBDA_SIGNALS for s in sigs):
                contents.append("/" + LAMBDA_ONE_ENTITY)
            vs.append(rrb.TimeSeriesView(name=name, origin="/", contents=contents))
        cells.append(vs[0] if len(vs) == 1 else rrb.Vertical(*vs, name=title))
    if loop_torque(chans):
        cells.append(rrb.Spatial2DView(
            name="speed-torque loop (x rpm, y Nm)", origin="/",
            contents=["/" + (f"{p}/" if p else "") + LOOP_ENTITY for p in prefixes],
            time_ranges=rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                             end=rrb.TimeRangeBoundary.cursor_relative()),
        ))
    if events:
        cells.append(rrb.TextLogView(name="events", origin="/"))
    if not cells:
        cells.append(rrb.TimeSeriesView(name="signals", origin="/"))
    return rrb.Blueprint(rrb.Grid(*cells), collapse_panels=True)


def _send_styles(rec: rr.RecordingStream, channels, prefix: str = "") -> None:
    color = PREFIX_COLORS.get(prefix)
    for s in channels:
        unit = BY_NAME[s].unit if s in BY_NAME else ""
        label = (f"{prefix}: " if prefix else "") + s + (f" [{unit}]" if unit and unit != "-" else "")
        kw = {"colors": [color]} if color else {}
        rec.log(entity_path(s, prefix), rr.SeriesLines(names=label, **kw), static=True)
    if loop_torque(channels):
        kw = {"colors": [color]} if color else {}
        rec.log((f"{prefix}/" if prefix else "") + LOOP_ENTITY,
                rr.Points2D.from_fields(radii=rr.components.Radius.ui_points(2.0), **kw), static=True)
    if any(s in LAMBDA_SIGNALS for s in channels):
        rec.log(LAMBDA_ONE_ENTITY, rr.SeriesLines(names="lambda = 1", colors=[[128, 128, 128]]), static=True)


def _send_series(rec: rr.RecordingStream, path: str, t_s: np.ndarray, v: np.ndarray) -> None:
    ok = np.isfinite(v) & np.isfinite(t_s)
    if ok.any():
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t_s[ok])],
                         columns=rr.Scalars.columns(scalars=v[ok]))


def _send_loop(rec: rr.RecordingStream, path: str, t_s: np.ndarray, speed: np.ndarray, torque: np.ndarray) -> None:
    ok = np.isfinite(speed) & np.isfinite(torque)
    if ok.any():
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t_s[ok])],
                         columns=rr.Points2D.columns(positions=np.c_[speed[ok], torque[ok]]))


def _send_lambda_one(rec: rr.RecordingStream, t0: float, t1: float) -> None:
    ts = np.array([t0, t1] if t1 > t0 else [t0])
    rec.send_columns(LAMBDA_ONE_ENTITY, indexes=[rr.TimeColumn(TIMELINE, duration=ts)],
                     columns=rr.Scalars.columns(scalars=np.ones(len(ts))))


# ---------------------------------------------------------------- the sink


class RerunSink:
    """A ``bench.sinks.Sink`` streaming to an .rrd file or a viewer.

    ``mode``: ``"save"`` (default path: ``run.rrd`` in the run folder, or ``path``),
    ``"off"`` (does nothing) or a viewer URL. ``status`` says what happened
    (``saved <path>``, ``connected to <url>``, ``viewer unreachable at <url> ...``);
    it is also put in ``run.meta["rerun"]`` for run.json.
    """

    name = "rerun"

    def __init__(self, mode: str = "save", path: Path | None = None, *, batch_s: float = 0.5,
                 min_wall_s: float = 0.1, max_rows: int = 20_000, application_id: str = "bench",
                 probe_timeout_s: float = 0.5):
        self.mode = parse_mode(mode)
        self.path = Path(path) if path is not None else None
        self.batch_s, self.min_wall_s, self.max_rows = batch_s, min_wall_s, max_rows
        self.application_id = application_id
        self.probe_timeout_s = probe_timeout_s
        self.status = "off" if self.mode == "off" else "not opened"
        self.reachable: bool | None = None
        self.rrd_path: Path | None = None
        self.recording_id: str | None = None
        self.batches = 0
        self.samples = 0
        self.errors: list[str] = []
        self._rec: rr.RecordingStream | None = None
        self._run: RunInfo | None = None
        # per set of signal names: flat float buffers (times, row-major values); no per-sample
        # Python containers, which keeps the garbage collector out of the hot path
        self._bufs: dict[tuple[str, ...], tuple[array, array]] = {}
        self._n = 0
        self._t_first = self._t_last = math.nan
        self._styled: set[str] = set()
        self._loop_torque: str | None = None
        self._bp_channels: list[str] = []
        self._wall = 0.0

    # -- Sink interface
    def open(self, run: RunInfo) -> None:
        self._run = run
        if self.mode == "off":
            return
        self.recording_id = str(run.meta.get("run_id") or (run.run_dir.name if run.run_dir else uuid.uuid4().hex))
        rec = rr.RecordingStream(self.application_id, recording_id=self.recording_id, send_properties=True)
        target: Path | None = None
        if self.mode == "save":
            target = self.path or (run.run_dir / "run.rrd" if run.run_dir else None)
            if target is None:
                self.status = "off (no run folder and no path to save to)"
                run.meta["rerun"] = self.status
                return
        else:
            self.reachable, why = viewer_reachable(self.mode, self.probe_timeout_s)
            if self.reachable:
                rec.connect_grpc(self.mode)
                self.status = why
            else:
                target = self.path or (run.run_dir / "run.rrd" if run.run_dir else None)
                self.status = why + (f"; saving {target} instead" if target else "; nothing recorded")
                log.warning("rerun: %s", self.status)
                if target is None:
                    run.meta["rerun"] = self.status
                    return
        if target is not None:
            target.parent.mkdir(parents=True, exist_ok=True)
            rec.save(target)
            self.rrd_path = target
            if self.mode == "save":
                self.status = f"saved {target}"
        self._rec = rec
        rec.send_recording_name(f"{run.experiment}" + (f" ({run.run_dir.name})" if run.run_dir else ""))
        # (rr.AnyValues/send_property would import pandas, ~1 s; a text event is enough)
        rec.set_time(TIMELINE, duration=0.0)
        rec.log("run/events", rr.TextLog(f"run {run.experiment}: seed {run.seed}, dt {run.dt_s:g} s, "
                                         f"logging {run.rate_Hz:g} Hz, {len(run.channels)} signals"))
        self._bp_channels = list(run.channels)
        rec.send_blueprint(build_blueprint(self._bp_channels))
        self._loop_torque = loop_torque(run.channels)
        self._style(run.channels)
        self._wall = time.monotonic()
        run.meta["rerun"] = self.status

    def write(self, t_s: float, values: Mapping[str, float]) -> None:
        if self._rec is None:
            return
        buf = self._buffer(tuple(values))
        if self._n == 0:
            self._t_first = t_s
        buf[0].append(t_s)
        buf[1].extend(values.values())
        self._t_last = t_s
        self._n += 1
        self.samples += 1
        self._maybe_flush(t_s)

    def write_block(self, times: np.ndarray, names: tuple[str, ...], rows: np.ndarray) -> None:
        """Many samples at once (``rows[i]`` over ``names`` at ``times[i]``; fast mode): appended
        to the buffers as they are, without a Python call per sample. The loop's jitter and
        overrun counters are 0 there (no deadlines), as ``SinkRunner`` gives a sink without
        this method; absent values (NaN: an analyser before its first reading) are left out
        when the columns are sent."""
        n = len(times)
        if self._rec is None or not n:
            return
        buf = self._buffer(tuple(names) + BLOCK_ZEROS)
        if self._n == 0:
            self._t_first = float(times[0])
        buf[0].frombytes(np.ascontiguousarray(times, dtype=float).tobytes())
        block = np.zeros((n, len(names) + len(BLOCK_ZEROS)))
        block[:, :len(names)] = rows
        buf[1].frombytes(block.tobytes())
        self._t_last = float(times[-1])
        self._n += n
        self.samples += n
        self._maybe_flush(self._t_last)

    def _maybe_flush(self, t_s: float) -> None:
        if self._n >= self.max_rows or (t_s - self._t_first >= self.batch_s
                                        and time.monotonic() - self._wall >= self.min_wall_s):
            self._flush()

    def _buffer(self, keys: tuple[str, ...]) -> tuple[array, array]:
        """The buffers of one set of signal names (a new set is styled and laid out first)."""
        buf = self._bufs.get(keys)
        if buf is None:  # a new set of signals (e.g. a 1 Hz analyser reading in this sample)
            buf = self._bufs[keys] = (array("d"), array("d"))
            self._style(keys)
            extra = [k for k in keys if k not in self._bp_channels]
            if extra:  # signals that RunInfo.channels did not announce: lay them out too
                self._bp_channels += extra
                self._rec.send_blueprint(build_blueprint(self._bp_channels))
                self._loop_torque = self._loop_torque or loop_torque(self._bp_channels)
        return buf

    def close(self, outcome: str) -> None:
        rec = self._rec
        if rec is None:
            return
        try:
            self._flush()
            rec.set_time(TIMELINE, duration=0.0 if math.isnan(self._t_last) else self._t_last)
            rec.log("run/events", rr.TextLog(f"run ended: {outcome}"))
            rec.flush(timeout_sec=5.0)
        except Exception as e:  # noqa: BLE001 - a viewer that went away must not fail the run
            self.errors.append(f"{type(e).__name__}: {e}")
            self.status += f"; {type(e).__name__}: {e}"
            log.warning("rerun: %s", e)
        finally:
            self._rec = None
            try:
                rec.disconnect()
            except Exception as e:  # noqa: BLE001
                self.errors.append(f"disconnect: {e}")
            if self._run is not None:
                self._run.meta["rerun"] = self.status

    # -- internals
    def _style(self, channels) -> None:
        new = [c for c in channels if c not in self._styled]
        if new and self._rec is not None:
            self._styled.update(new)
            _send_styles(self._rec, new)

    def _flush(self) -> None:
        rec = self._rec
        if rec is None or self._n == 0:
            return
        series: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        loop: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        t_lo, t_hi = math.inf, -math.inf
        tq = self._loop_torque
        for keys, (tb, vb) in self._bufs.items():
            if not tb:
                continue
            t = np.frombuffer(tb, dtype=float).copy()
            data = np.frombuffer(vb, dtype=float).reshape(len(t), len(keys)).copy()
            cols = dict(zip(keys, data.T))
            for k, v in cols.items():
                series.setdefault(k, []).append((t, v))
            if tq and tq in cols and LOOP_SPEED in cols:
                loop.append((t, cols[LOOP_SPEED], cols[tq]))
            t_lo, t_hi = min(t_lo, t[0]), max(t_hi, t[-1])
        self._bufs = {k: (array("d"), array("d")) for k in self._bufs}
        self._n = 0

        def merged(parts):  # one time-ordered column per entity, even from several signal sets
            if len(parts) == 1:
                return parts[0]
            cat = [np.concatenate(x) for x in zip(*parts)]
            o = np.argsort(cat[0], kind="stable")
            return [c[o] for c in cat]

        for k, parts in series.items():
            _send_series(rec, entity_path(k), *merged(parts))
        if loop:
            _send_loop(rec, LOOP_ENTITY, *merged(loop))
        if any(k in LAMBDA_SIGNALS for k in series):
            _send_lambda_one(rec, float(t_lo), float(t_hi))
        self.batches += 1
        self._wall = time.monotonic()


# ---------------------------------------------------------------- offline logs


#: samples per series at most in a review's recording: a longer log is sent as the min and max of
#: RRD_MAX_POINTS / 2 equal buckets (bench.numerics.downsample.minmax), so its .rrd stays a
#: fraction of the log's size and every peak is still drawn
RRD_MAX_POINTS = 100_000


def write_rrd(path: Path, logs, *, recording_id: str | None = None, application_id: str = "bench-review",
              events: Mapping[str, list[tuple[float, str]]] | None = None) -> Path:
    """Write one Log, or ``{"a": log_a, "b": log_b}`` (overlaid under a/ and b/), as an .rrd
    with the bench blueprint (each series at most ``RRD_MAX_POINTS`` samples). ``events``:
    ``{prefix: [(t_s, text), ...]}`` logged as text (e.g. the transients a review found) under ``<prefix>/events``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # written under a temp name and renamed when whole: a failure (a full disk) leaves no partial .rrd
    part = path.with_name(path.name + ".partial")
    try:
        _write_rrd(part, logs, recording_id, application_id, events)
        os.replace(part, path)
    except BaseException as e:
        part.unlink(missing_ok=True)
        if isinstance(e, OSError) or not isinstance(e, Exception):
            raise
        # (the Rerun SDK's file writer reports a write error as its own exception)
        raise OSError(errno.EIO, f"the Rerun recording could not be written ({type(e).__name__}: {e}); "
                                 "nothing was left there", str(path)) from None
    return path


def _write_rrd(path: Path, logs, recording_id, application_id, events) -> None:
    named = logs if isinstance(logs, Mapping) else {"": logs}
    rec = rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)
    rec.save(path)
    try:
        prefixes = tuple(named)
        order = {n: i for i, n in enumerate(BY_NAME)}
        channels = sorted({c for lg in named.values() for c in lg.channels}, key=lambda c: (order.get(c, len(order)), c))
        rec.send_recording_name(" vs ".join(lg.name for lg in named.values()))
        rec.send_blueprint(build_blueprint(channels, prefixes, events=any((events or {}).values())))
        t_lo, t_hi = math.inf, -math.inf
        for prefix, lg in named.items():
            _send_styles(rec, lg.channels, prefix)
            t = lg.time_s
            for k, v in lg.channels.items():  # a long log: each series' min/max buckets (its peaks kept)
                _send_series(rec, entity_path(k, prefix), *minmax(t, v, RRD_MAX_POINTS))
            tq = loop_torque(lg.channels)
            if tq:
                sp, tqv = lg.channels[LOOP_SPEED], lg.channels[tq]
                i = np.unique(np.r_[minmax_indices(sp, RRD_MAX_POINTS // 2), minmax_indices(tqv, RRD_MAX_POINTS // 2)])
                _send_loop(rec, (f"{prefix}/" if prefix else "") + LOOP_ENTITY, t[i], sp[i], tqv[i])
            if len(t):
                t_lo, t_hi = min(t_lo, float(t[0])), max(t_hi, float(t[-1]))
            ev = (events or {}).get(prefix, [])
            if ev:
                rec.send_columns((f"{prefix}/" if prefix else "") + "events",
                                 indexes=[rr.TimeColumn(TIMELINE, duration=np.array([e[0] for e in ev], dtype=float))],
                                 columns=rr.TextLog.columns(text=[e[1] for e in ev]))
        if any(s in LAMBDA_SIGNALS for s in channels) and math.isfinite(t_lo):
            _send_lambda_one(rec, t_lo, t_hi)
        rec.flush(timeout_sec=30.0)
    finally:
        rec.disconnect()


def read_rrd(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Scalar series of an .rrd's first recording: ``{entity path: (t_s, values)}`` sorted by time."""
    acc: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for ch in rr.chunk.RrdReader(str(path)).stream():
        if ch.is_static or TIMELINE not in ch.timeline_names:
            continue
        rb = ch.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names:
            continue
        t = rb.column(TIMELINE).cast("int64").to_numpy().astype(float) * 1e-9
        v = np.asarray([x[0] if x else math.nan for x in rb.column("Scalars:scalars").to_pylist()], dtype=float)
        acc.setdefault(ch.entity_path.lstrip("/"), []).append((t, v))
    out = {}
    for k, parts in acc.items():
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        o = np.argsort(t, kind="stable")
        out[k] = (t[o], v[o])
    return out


def rrd_blueprint_views(path: Path) -> dict[str, dict]:
    """The views of the blueprint(s) in an .rrd: ``{view name: {"class": ..., "contents": [...]}}``
    (empty when the file has no blueprint)."""
    r = rr.chunk.RrdReader(str(path))
    views: dict[str, dict] = {}
    for bp in r.blueprints():
        for ch in r.stream(store=bp):
            parts = ch.entity_path.strip("/").split("/")
            if parts[0] != "view" or len(parts) < 2:
                continue
            d = views.setdefault(parts[1], {})
            row = {k: v[-1] for k, v in ch.to_record_batch().to_pydict().items() if v}
            if len(parts) == 2:
                d["class"] = (row.get("ViewBlueprint:class_identifier") or [None])[0]
                d["name"] = (row.get("ViewBlueprint:display_name") or [None])[0]
            elif parts[2] == "ViewContents":
                d["contents"] = list(row.get("ViewContents:query") or [])
    return {d.get("name") or k: {"class": d.get("class"), "contents": d.get("contents", [])} for k, d in views.items()}


class RerunRecording(RunExtension):
    """``--rerun`` as a run extension (bench.run_extension): the mode checked before anything is
    written; a run writing files streams to run.rrd (``save``) or the viewer."""

    name = "rerun"

    def check(self, run: RunContext) -> None:
        parse_mode(run.config.rerun)

    def open(self, run: RunContext) -> Opened | None:
        if run.run_dir is None:
            return None
        mode = run.config.rerun
        return Opened(sinks=[RerunSink(mode, run.run_dir / "run.rrd" if mode == "save" else None)])
