"""The real-time loop (SPEC 9): fixed physics step, multi-rate tasks, pacing, sinks on threads.

The loop knows nothing about engines. It calls ``step(t_s, dt_s) -> signals`` once per
physics step and, after the step that brings simulated time to a multiple of a task's
period, calls that task with ``(t_end_s, signals)``; ``signals`` is a fresh dict: the
step's outputs plus ``loop.jitter_us`` (this step's start jitter) and ``loop.overruns``
(the running overrun count).

In fast mode a model that can run many steps in one call may be given as ``advance``:
``advance(k_start, k_end, steps_per_s, dt_s) -> signals`` runs steps k_start .. k_end-1
(step k at t_k = k / steps_per_s, the times ``step`` would get) and returns the signals
after the last one. The loop then calls it once per segment (the steps up to the next due
task) instead of ``step`` once per step; the tasks see the same values. If it raises, an
attribute ``step_index`` on the exception names the step that failed (else the segment's
first step is taken).

A *block task* (:class:`BlockTask`, fast mode with ``advance`` only) is a periodic task whose
samples the model records itself: ``advance(..., record=task.recorder)`` fills the recorder's
rows at the task's due steps inside one call, and the loop hands them over as one block,
``fn(times, rows)``, per segment (segments of up to ``BLOCK_SEGMENT`` steps): no Python call
per sample, the same values (the 1 kHz logger's path).

Pacing, one code path for every speed (``_Pacer.wait`` is the only difference):

* deadline of step k: ``start_ns + floor(k * dt_s / speed * 1e9)`` computed exactly with
  integer/Fraction arithmetic from the start, never by accumulating a float, so there
  is no drift however long the run (this is ``due += period`` without rounding error);
* the loop sleeps until ~0.3 ms before the deadline, then spins on
  ``time.perf_counter_ns`` (monotonic) up to it;
* jitter = actual step start - deadline (>= 0, since the loop never starts early);
* **overrun**: a step whose start is more than one full period (``dt_s / speed``) after
  its deadline, i.e. jitter > period. A late loop never skips steps (simulated time is never
  lost); what it does about the lost wall time is its **catch-up policy** (``catch_up``):
  ``burst`` (default) runs the late steps back to back until it has caught up with its
  deadlines; ``skip`` moves every later deadline by the overrun's lateness, so the loop is on
  time again at once and simulated time lags wall time by the skipped seconds from then on.
* **overload state** (``LoopResult.overload``, run.json's ``loop.overload``): overruns, late
  spells (runs of consecutive overruns), the longest stall (the largest lateness), the policy
  and what it did (seconds skipped, or the steps run back to back to catch up), how late the
  loop was at its end, and what each input source (``inputs``: objects with
  ``input_stats()``: ``handled``, ``dropped``, ``deferred``, ``budget_per_step``; the CAN bridge
  and the XCP slave) handled, left for later steps and dropped over its per-step budget. A completed run with overruns or dropped input says so in its ``reason``
  ("overloaded: ..."); a late spell whose stall exceeded ``STALL_WARN_S`` is logged when it
  ends (at most once a second).
* ``speed="fast"``: no clock is read, jitter and overruns are 0, so fast runs are
  deterministic (no clock value ever enters the signals);
* while pacing, the GIL switch interval is cut to 0.1 ms (a sink thread holding the GIL
  would otherwise delay a step by up to 5 ms) and ``gc.freeze()`` keeps collections short;
  both are undone when ``run()`` returns.

Ending: after ``duration_s`` (``None`` = until stopped), when ``stop_event`` is set
(outcome ``interrupted``), on ``KeyboardInterrupt`` (``interrupted``) or when the step or a
task raises (outcome ``failed``). Exceptions are **not re-raised**: ``run()`` always
returns a :class:`LoopResult` so the caller can close its sinks and write ``run.json``;
the exception is kept in ``LoopResult.exception`` and :meth:`LoopResult.raise_if_failed`
re-raises it.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import queue
import signal as _signal
import sys
import threading
import time
import traceback
from array import array
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Callable, Iterator, Literal, Mapping

from bench.config import ConfigError
from bench.sinks import RunInfo, Sink, SinkWriteError, is_write_error

__all__ = [
    "Task",
    "RealTimeLoop",
    "LoopResult",
    "SinkRunner",
    "install_signal_handlers",
    "handle_stop_signals",
    "SignalState",
    "Sink",
    "RunInfo",
]

_log = logging.getLogger("bench.loop")

SPIN_NS = 300_000  # spin (busy-wait) for the last 0.3 ms before a deadline
MAX_SEGMENT = 100  # steps between stop_event checks when no task falls due sooner
BLOCK_SEGMENT = 1000  # the same with a block task (its samples do not end a segment)
SWITCH_INTERVAL_S = 1e-4  # GIL switch interval while pacing (see RealTimeLoop.run)
CATCH_UP = ("burst", "skip")  # what a late paced loop does (module docstring)
STALL_WARN_S = 0.05  # a late spell that stalled this long is logged when it ends


# a paced run's speed factor: slower than 1/1000 or faster than 1000x real time is not pacing (use fast)
SPEED_FACTOR_MIN, SPEED_FACTOR_MAX = 1e-3, 1e3


def check_catch_up(catch_up: object) -> str:
    """``catch_up`` when it is a policy of CATCH_UP; ConfigError naming them otherwise."""
    if catch_up not in CATCH_UP:
        raise ConfigError(f"catch-up policy {catch_up!r}: use one of {', '.join(CATCH_UP)} (burst: run the late steps "
                          "back to back; skip: move the later deadlines, simulated time lags wall time)")
    return catch_up  # type: ignore[return-value]


def _exact(x: float) -> Fraction:
    """The decimal value a user wrote (0.001 -> 1/1000), not its binary approximation."""
    return Fraction(repr(float(x)))


def _steps_per(period_s: float, dt_s: float, what: str) -> int:
    ratio = period_s / dt_s
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ConfigError(
            f"{what}: period {period_s!r} s is not a whole multiple of the physics step "
            f"dt_s={dt_s!r} s (allowed: k * dt_s, k = 1, 2, ...)"
        )
    return n


@dataclass(frozen=True)
class Task:
    """A periodic task: ``fn(t_s, signals)`` every ``period_s`` of simulated time."""

    name: str
    period_s: float
    fn: Callable[[float, Mapping[str, float]], None]


@dataclass
class BlockTask:
    """A periodic task fed in blocks: ``fn(times, rows)`` with the rows ``recorder`` (e.g.
    ``bench.assembly.Recorder``: ``every``, ``capacity``, ``take()``) took at every due step."""

    name: str
    period_s: float
    fn: Callable[[Any, Any], None]
    recorder: Any


@dataclass
class LoopResult:
    steps: int
    sim_time_s: float
    outcome: Literal["completed", "interrupted", "failed"]
    reason: str | None
    overruns: int
    jitter_p50_us: float
    jitter_p99_us: float
    jitter_max_us: float
    wall_time_s: float
    speed: str
    task_calls: dict[str, int] = field(default_factory=dict)
    exception: BaseException | None = field(default=None, repr=False)
    traceback: str | None = field(default=None, repr=False)
    overload: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able statistics (for ``run.json``'s ``loop`` entry)."""
        return {
            "steps": self.steps,
            "sim_time_s": self.sim_time_s,
            "outcome": self.outcome,
            "reason": self.reason,
            "overruns": self.overruns,
            "jitter_p50_us": self.jitter_p50_us,
            "jitter_p99_us": self.jitter_p99_us,
            "jitter_max_us": self.jitter_max_us,
            "wall_time_s": self.wall_time_s,
            "speed": self.speed,
            "task_calls": dict(self.task_calls),
            "overload": dict(self.overload),
        }

    def raise_if_failed(self) -> None:
        if self.exception is not None:
            raise self.exception


class _Pacer:
    """Deadlines against the monotonic clock; ``factor=None`` is fast mode (no clock).

    In paced mode ``wait`` records every step's jitter (ns) in ``jitters`` and counts
    ``overruns``; in fast mode it returns 0 and records nothing.
    """

    def __init__(self, dt_s: float, factor: float | None, clock_ns: Callable[[], int] = time.perf_counter_ns,
                 catch_up: str = "burst"):
        self.factor = factor
        self.clock_ns = clock_ns
        self.start_ns = 0
        self.overruns = 0
        self.jitters = array("q")
        self.skip = check_catch_up(catch_up) == "skip"
        self.reset_overload()
        self.period_ns = math.inf
        if factor is not None:
            period = _exact(dt_s) * 10**9 / _exact(factor)  # wall ns per step, exact
            self._num, self._den = period.numerator, period.denominator
            self.period_ns = period.numerator / period.denominator
        else:
            self.wait = self._fast_wait  # type: ignore[method-assign]

    def reset_overload(self) -> None:
        self.spells = 0  # late spells (runs of consecutive overruns)
        self.late_since = -1  # the step that began the current late spell (-1: on time)
        self.spell_worst_ns = 0
        self.behind_steps = 0  # steps run back to back to catch up (burst), over all spells
        self.skipped_ns = 0  # wall time the deadlines were moved by (skip)
        self._warned_s = -math.inf

    def start(self) -> None:
        if self.factor is not None:
            self.start_ns = self.clock_ns()

    def deadline_ns(self, k: int) -> int:
        """Deadline of step k: start + floor(k * dt / speed), exact integer arithmetic."""
        return self.start_ns + (k * self._num) // self._den

    @staticmethod
    def _fast_wait(k: int) -> int:
        return 0

    def wait(self, k: int) -> int:
        """Wait for step k's deadline; return its jitter in ns (0 in fast mode)."""
        due = self.start_ns + (k * self._num) // self._den
        clock = self.clock_ns
        now = clock()
        if due - now > SPIN_NS:
            time.sleep((due - now - SPIN_NS) * 1e-9)
            now = clock()
        while now < due:
            now = clock()
        jit = now - due
        self.jitters.append(jit)
        if jit > self.period_ns:
            self.overruns += 1
            if self.late_since < 0:
                self.late_since, self.spell_worst_ns = k, 0
                self.spells += 1
            self.spell_worst_ns = max(self.spell_worst_ns, jit)
            if self.skip:  # the later deadlines move: on time from the next step
                self.start_ns += jit
                self.skipped_ns += jit
        elif self.late_since >= 0:
            self._spell_ended(k)
        return jit

    def _spell_ended(self, k: int) -> None:
        steps, worst = k - self.late_since, self.spell_worst_ns
        self.behind_steps += steps
        self.late_since = -1
        now_s = time.monotonic()
        if worst * 1e-9 >= STALL_WARN_S and now_s - self._warned_s >= 1.0:
            self._warned_s = now_s
            _log.warning("real-time loop stalled %.3f s; %s", worst * 1e-9,
                         f"skipped it (deadlines moved; {self.skipped_ns * 1e-9:.3f} s skipped so far)" if self.skip
                         else f"caught up by running {steps} late steps back to back")

    def overload(self, steps: int, longest_s: float) -> dict[str, Any]:
        """The overload state after ``steps`` steps, ``longest_s`` the largest lateness (module docstring)."""
        behind_ns = 0
        if self.late_since >= 0:  # still late at the end
            behind_ns = max(0, self.clock_ns() - self.deadline_ns(steps))
        return {"overruns": self.overruns, "late_spells": self.spells,
                "longest_stall_s": longest_s,
                "catch_up": "skip" if self.skip else "burst",
                "skipped_s": self.skipped_ns * 1e-9,
                "caught_up_steps": self.behind_steps,
                "behind_at_end_s": behind_ns * 1e-9}


class RealTimeLoop:
    def __init__(
        self,
        step: Callable[[float, float], Mapping[str, float]],
        dt_s: float,
        speed: str | float = "fast",
        tasks: list[Task] | tuple[Task, ...] = (),
        duration_s: float | None = None,
        stop_event: threading.Event | None = None,
        *,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        advance: Callable[..., Mapping[str, float]] | None = None,
        block: BlockTask | None = None,
        catch_up: str = "burst",
        inputs: Mapping[str, Any] | None = None,
    ):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"dt_s: {dt_s!r} must be a finite number > 0")
        self.step = step
        self.advance = advance
        self.dt_s = float(dt_s)
        self.speed_label, factor = self._parse_speed(speed)
        self.pacer = _Pacer(self.dt_s, factor, clock_ns, catch_up)
        self.inputs = dict(inputs or {})  # name -> object with input_stats() (handled, dropped, budget_per_step)
        if duration_s is None or duration_s == math.inf:
            self.n_steps: int | None = None
        else:
            if not (isinstance(duration_s, (int, float)) and duration_s >= 0 and math.isfinite(duration_s)):
                raise ConfigError(f"duration_s: {duration_s!r} must be a number >= 0 (or None: until stopped)")
            self.n_steps = math.floor(duration_s / self.dt_s + 1e-9)
        self.tasks = list(tasks)
        self._every = [_steps_per(t.period_s, self.dt_s, f"task {t.name!r}") for t in self.tasks]
        self.block = block
        if block is not None:
            if advance is None or factor is not None:
                raise ConfigError(f"block task {block.name!r}: only in fast mode with an advance function")
            every = _steps_per(block.period_s, self.dt_s, f"task {block.name!r}")
            if every != block.recorder.every:
                raise ConfigError(f"block task {block.name!r}: its recorder records every {block.recorder.every} "
                                  f"steps, the task is due every {every}")
            self._block_segment = max(1, min(BLOCK_SEGMENT, block.recorder.capacity * every))
        self.stop_event = threading.Event() if stop_event is None else stop_event

    @staticmethod
    def _parse_speed(speed: str | float) -> tuple[str, float | None]:
        if speed == "fast":
            return "fast", None
        if speed == "realtime":
            return "realtime", 1.0
        try:
            factor = float(speed.rstrip("xX")) if isinstance(speed, str) else float(speed)  # "20", "20x", 20
        except (TypeError, ValueError):
            factor = math.nan
        if not (math.isfinite(factor) and SPEED_FACTOR_MIN <= factor <= SPEED_FACTOR_MAX):
            raise ConfigError(f"speed: {speed!r} is not allowed; use 'fast', 'realtime' or a factor > 0, from "
                              f"{SPEED_FACTOR_MIN:g} to {SPEED_FACTOR_MAX:g} (e.g. 2.5)")
        return f"{factor:g}x", factor

    def run(self) -> LoopResult:
        dt = self.dt_s
        step = self.step
        pacer = self.pacer
        wait = pacer.wait
        stop = self.stop_event
        tasks, every = self.tasks, self._every
        calls = [0] * len(tasks)
        block = self.block
        block_calls = 0
        segment = self._block_segment if block is not None else MAX_SEGMENT
        next_due = list(every)  # step count at which each task is next due
        nearest = min(next_due) if next_due else -1
        n_steps = self.n_steps
        fast = pacer.factor is None
        advance = self.advance if fast else None
        # t_k = k / (1/dt): with 1/dt a whole number this is the double nearest the exact
        # decimal time (0.35, not 0.35000000000000003)
        inv = round(1.0 / dt)
        if not (inv >= 1 and abs(1.0 / dt - inv) < 1e-9 * inv):
            inv = 1.0 / dt
        outcome, reason, exc, tb = "completed", None, None, None
        done = k = 0  # steps completed; index of the step in progress
        in_tasks = False
        if not fast:
            # a sink thread holding the GIL would delay the loop thread by up to the switch
            # interval (5 ms by default): shorten it while pacing; freeze the objects that
            # exist now so the collector's passes stay short. Both restored afterwards.
            old_switch = sys.getswitchinterval()
            sys.setswitchinterval(min(old_switch, SWITCH_INTERVAL_S))
            gc.freeze()
        pacer.overruns, pacer.jitters = 0, array("q")
        pacer.reset_overload()
        wall0 = time.perf_counter()
        pacer.start()
        try:
            while n_steps is None or done < n_steps:
                if stop.is_set():
                    outcome, reason = "interrupted", "stop requested"
                    break
                # a segment: the steps up to the next due task (at most MAX_SEGMENT steps)
                end = done + segment
                if 0 < nearest < end:
                    end = nearest
                if n_steps is not None and n_steps < end:
                    end = n_steps
                jit = 0
                if block is not None:
                    k = done
                    out = advance(done, end, inv, dt, record=block.recorder)
                    times, rows = block.recorder.take()
                    if len(times):
                        block.fn(times, rows)
                        block_calls += len(times)
                elif advance is not None:
                    k = done
                    out = advance(done, end, inv, dt)
                else:
                    for k in range(done, end):
                        jit = wait(k)
                        out = step(k / inv, dt)
                done = end
                if done == nearest:
                    in_tasks = True
                    values = dict(out)
                    values["loop.jitter_us"] = jit * 1e-3
                    values["loop.overruns"] = float(pacer.overruns)
                    t_end = done / inv
                    for i, task in enumerate(tasks):
                        if next_due[i] == done:
                            task.fn(t_end, values)
                            calls[i] += 1
                            next_due[i] += every[i]
                    nearest = min(next_due)
                    in_tasks = False
        except KeyboardInterrupt:
            outcome, reason = "interrupted", "KeyboardInterrupt"
            done = done if in_tasks else k
        except Exception as e:  # noqa: BLE001 - reported in the result, see module docstring
            outcome, reason, exc = "failed", f"{type(e).__name__}: {e}", e
            tb = traceback.format_exc()
            if not in_tasks:
                failed = getattr(e, "step_index", None) if advance is not None else None
                done = failed if isinstance(failed, int) else k
        finally:
            if block is not None:  # the rows of a segment that stopped early (a fault, an interrupt)
                times, rows = block.recorder.take()
                keep = times <= done / inv + 1e-9 * dt  # not the failed step's own row
                times, rows = times[keep], rows[keep]
                if len(times):
                    try:
                        block.fn(times, rows)
                        block_calls += len(times)
                    except Exception as e:  # noqa: BLE001 - the run's own failure is reported first
                        if exc is None:
                            outcome, reason, exc = "failed", f"{type(e).__name__}: {e}", e
            if not fast:
                sys.setswitchinterval(old_switch)
                gc.unfreeze()
        wall = time.perf_counter() - wall0
        if pacer.jitters:
            import numpy as np

            j = np.frombuffer(pacer.jitters, dtype=np.int64) * 1e-3
            p50, p99, jmax = (float(x) for x in (np.percentile(j, 50), np.percentile(j, 99), j.max()))
        else:
            p50 = p99 = jmax = 0.0
        overload = self._overload(done, fast, jmax * 1e-6)
        if outcome == "completed" and overload["state"] == "overloaded":
            reason = overload["summary"]
        return LoopResult(
            steps=done,
            sim_time_s=done / inv,
            outcome=outcome,  # type: ignore[arg-type]
            reason=reason,
            overruns=pacer.overruns,
            jitter_p50_us=p50,
            jitter_p99_us=p99,
            jitter_max_us=jmax,
            wall_time_s=wall,
            speed=self.speed_label,
            task_calls={**{t.name: c for t, c in zip(tasks, calls)}, **({block.name: block_calls} if block else {})},
            exception=exc,
            traceback=tb,
            overload=overload,
        )

    def _overload(self, steps: int, fast: bool, longest_s: float) -> dict[str, Any]:
        """The run's overload state: the pacer's, each input's handled/dropped counts, a summary."""
        out: dict[str, Any] = {"paced": not fast, **self.pacer.overload(steps, longest_s)}
        if fast:
            out["catch_up"] = "none (fast mode has no deadlines)"
        inputs = {}
        for name, src in self.inputs.items():
            try:
                inputs[name] = dict(src.input_stats())
            except Exception as e:  # noqa: BLE001 - the run's result must still be described
                inputs[name] = {"error": f"{type(e).__name__}: {e}"}
        out["inputs"] = inputs
        busy = {k: v for k, v in inputs.items() if v.get("dropped") or v.get("deferred")}
        parts = []
        if out["overruns"]:
            how = (f"{out['skipped_s']:.3f} s of wall time skipped (catch-up: skip; simulated time lags by that)"
                   if out["catch_up"] == "skip" else
                   f"caught up by running {out['caught_up_steps']:,} late steps back to back (catch-up: burst)")
            if out["behind_at_end_s"] > 0:
                how += f"; {out['behind_at_end_s']:.3f} s behind at the end"
            parts.append(f"{out['overruns']:,} of {steps:,} steps started more than a period late in "
                         f"{out['late_spells']:,} late spell(s), longest stall {out['longest_stall_s'] * 1e3:.1f} ms; {how}")
        for k, v in busy.items():
            what = [f"{v['dropped']:,} dropped"] if v.get("dropped") else []
            if v.get("deferred"):
                what.append(f"{v['deferred']:,} waited for a later step")
            budget = v.get("budget_per_step")
            parts.append(f"{k} input over its budget{f' of {budget} per step' if budget else ''}: {', '.join(what)}")
        out["state"] = "overloaded" if parts else "ok"
        out["summary"] = ("overloaded: " + "; ".join(parts)) if parts else "ok"
        return out


STOP_SIGNALS = tuple(getattr(_signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(_signal, n))


class SignalState:
    """What :func:`install_signal_handlers` saw: the first signal, if any.

    ``signal`` is its name (``"SIGTERM"``), ``signum`` its number; ``exit_code`` is the
    shell's convention for a process ended by it (128 + number: 130 SIGINT, 143 SIGTERM,
    129 SIGHUP), ``None`` before any signal. After :meth:`hold`, a repeated signal is only
    counted (``repeats``), not raised: the files and run.json are being written.
    """

    def __init__(self) -> None:
        self.signal: str | None = None
        self.signum: int | None = None
        self.repeats = 0
        self.held = False
        self._restore: Callable[[], None] | None = None

    @property
    def exit_code(self) -> int | None:
        return None if self.signum is None else 128 + int(self.signum)

    @property
    def reason(self) -> str | None:
        return None if self.signal is None else f"signal {self.signal}"

    def hold(self) -> None:
        """From now on a repeated signal does not raise KeyboardInterrupt (the run is closing)."""
        self.held = True

    def restore(self) -> None:
        """Put the previous handlers back (idempotent)."""
        if self._restore is not None:
            fn, self._restore = self._restore, None
            fn()


def handle_stop_signals(stop_event: threading.Event) -> SignalState:
    """SIGINT/SIGTERM/SIGHUP -> ``stop_event.set()``; returns the state (call ``restore()``).

    The non-``with`` form of :func:`install_signal_handlers`, for code whose handlers must
    stay installed through its own closing (``SignalState.hold``). Outside the main thread
    this installs nothing.
    """
    state = SignalState()
    if threading.current_thread() is not threading.main_thread():
        return state

    def handler(signum: int, _frame: Any) -> None:
        if stop_event.is_set() and state.signum is not None:
            state.repeats += 1
            if not state.held:
                raise KeyboardInterrupt
            return
        state.signal = _signal.Signals(signum).name
        state.signum = int(signum)
        stop_event.set()

    old = {s: _signal.signal(s, handler) for s in STOP_SIGNALS}

    def restore() -> None:
        for s, h in old.items():
            _signal.signal(s, h)

    state._restore = restore
    return state


@contextlib.contextmanager
def install_signal_handlers(stop_event: threading.Event) -> Iterator[SignalState]:
    """SIGINT/SIGTERM/SIGHUP -> ``stop_event.set()`` (the loop ends ``interrupted``); old handlers restored.

    A second signal while the stop is pending raises ``KeyboardInterrupt`` (the loop still
    reports ``interrupted``) unless ``SignalState.hold()`` was called. Outside the main
    thread this installs nothing.
    """
    state = handle_stop_signals(stop_event)
    try:
        yield state
    finally:
        state.restore()


_STOP = object()
_BLOCK = object()  # a queue item (_BLOCK, times, names, rows): many samples at once


class SinkRunner:
    """A sink on its own daemon thread behind a bounded queue.

    ``overflow="drop"`` (real time): ``put`` never blocks; a full queue drops the sample
    (``dropped`` += 1), the physics never waits for a sink. ``overflow="block"`` (fast mode,
    where no deadline is missed by waiting): ``put`` waits for room, so nothing is dropped
    and memory stays bounded by ``maxsize`` samples. (Handing samples over in batches was
    measured: no faster, so one at a time.)

    An exception from the sink is recorded in ``error`` (first one, as text) and the sink is
    not called again; later samples count as dropped. A *write error*
    (``bench.sinks.is_write_error``: a full disk, a file-size limit) is also ``fatal``: its
    reason names the file and errno, and ``stop_event`` (if given) is set so the run stops;
    the runner then ends it ``failed``. The sink's optional ``tick()`` is called at least
    every ``TICK_S`` of wall time, also while no samples arrive.
    """

    TICK_S = 0.2

    def __init__(self, sink: Sink, maxsize: int = 10_000, *, overflow: Literal["drop", "block"] = "drop",
                 stop_event: threading.Event | None = None):
        if maxsize < 1:
            raise ConfigError(f"SinkRunner maxsize: {maxsize!r} must be >= 1")
        if overflow not in ("drop", "block"):
            raise ConfigError(f"SinkRunner overflow: {overflow!r}; allowed: drop, block")
        self.sink = sink
        self.name = getattr(sink, "name", type(sink).__name__)
        self._q: queue.Queue[Any] = queue.Queue(maxsize)
        self.maxsize = maxsize
        self._block_rows = 0  # samples queued in blocks (bounded by maxsize like single samples)
        self._room = threading.Condition()
        self._thread: threading.Thread | None = None
        self.overflow = overflow
        self.stop_event = stop_event
        self.dropped = 0
        self.written = 0
        self.error: str | None = None
        self.fatal: str | None = None  # a write error: the run must end "failed" with this reason
        if overflow == "block":
            self.put = self._put_blocking  # type: ignore[method-assign]

    def open(self, run: RunInfo) -> None:
        """Open the sink on the caller's thread (errors surface before the run), start the thread."""
        try:
            self.sink.open(run)
        except Exception as e:
            if not is_write_error(e):
                raise
            self._failed(e)  # e.g. the disk is already full: the run stops at once, "failed"
        self._thread = threading.Thread(target=self._work, name=f"sink-{self.name}", daemon=True)
        self._thread.start()

    def put(self, t_s: float, values: Mapping[str, float]) -> None:
        """Queue one sample (the loop hands a fresh dict each time; it is not copied)."""
        try:
            self._q.put_nowait((t_s, values))
        except queue.Full:
            self.dropped += 1

    def _put_blocking(self, t_s: float, values: Mapping[str, float]) -> None:
        self._put_item((t_s, values), 1)

    def _put_item(self, item, n: int) -> None:
        while self.error is None:  # a dead sink would never make room
            try:
                self._q.put(item, timeout=0.5)
                return
            except queue.Full:
                if self._thread is None or not self._thread.is_alive():
                    break
        self.dropped += n

    def put_block(self, times, names: tuple[str, ...], rows) -> None:
        """Queue many samples at once (``rows[i]`` over ``names`` at ``times[i]``; the arrays are
        the caller's to give away). A sink with ``write_block`` takes them so; another gets
        one ``write(t, {name: value, "loop.jitter_us": 0, "loop.overruns": 0})`` per sample."""
        item = (_BLOCK, times, names, rows)
        n = len(times)
        with self._room:
            if self.overflow == "block":
                while (self._block_rows and self._block_rows + n > self.maxsize and self.error is None
                       and self._thread is not None and self._thread.is_alive()):
                    self._room.wait(0.5)
            elif self._block_rows and self._block_rows + n > self.maxsize:
                self.dropped += n
                return
            self._block_rows += n
        if self.overflow == "block":
            self._put_item(item, n)
            return
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += n
            self._done_rows(n)

    def _done_rows(self, n: int) -> None:
        with self._room:
            self._block_rows -= n
            self._room.notify_all()

    def _write_block(self, times, names, rows) -> None:
        wb = getattr(self.sink, "write_block", None)
        if wb is not None:
            wb(times, names, rows)
            return
        write = self.sink.write
        for t, row in zip(times.tolist(), rows.tolist()):
            values = dict(zip(names, row))
            values["loop.jitter_us"] = values["loop.overruns"] = 0.0
            write(t, values)

    def _failed(self, e: BaseException) -> None:
        text = str(e) if isinstance(e, SinkWriteError) else f"{type(e).__name__}: {e}"
        self.error = self.error or text
        if is_write_error(e) and self.fatal is None:
            self.fatal = f"{self.name}: {text}"
            if self.stop_event is not None:
                self.stop_event.set()

    def _work(self) -> None:
        q, write = self._q, self.sink.write
        tick = getattr(self.sink, "tick", None)
        tick_s = self.TICK_S
        last = time.monotonic()
        while True:
            try:
                item = q.get(timeout=tick_s) if tick is not None else q.get()
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if item is not None:
                blk = item[0] is _BLOCK
                n = len(item[1]) if blk else 1
                try:
                    if self.error is not None:
                        self.dropped += n
                        continue
                    try:
                        if blk:
                            self._write_block(*item[1:])
                        else:
                            write(*item)
                        self.written += n
                    except Exception as e:  # noqa: BLE001 - a broken sink must never stop the physics
                        self._failed(e)
                        self.dropped += n
                finally:
                    if blk:
                        self._done_rows(n)
            if tick is not None and self.error is None:
                now = time.monotonic()
                if item is None or now - last >= tick_s:
                    last = now
                    try:
                        tick()
                    except Exception as e:  # noqa: BLE001
                        self._failed(e)

    def close(self, outcome: str, timeout_s: float | None = None) -> None:
        """Drain the queue, join the thread, then ``sink.close(outcome)`` (errors recorded)."""
        if self._thread is not None:
            self._q.put(_STOP, timeout=timeout_s)
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self.error = self.error or f"sink thread did not finish within {timeout_s} s"
                return
            self._thread = None
        try:
            self.sink.close(outcome)
        except Exception as e:  # noqa: BLE001
            self._failed(e)

    def stats(self) -> dict[str, Any]:
        """For run.json: counts, the runner's error, and the sink's own ``errors`` if it keeps any."""
        out: dict[str, Any] = {"written": self.written, "dropped": self.dropped, "error": self.error}
        if self.fatal is not None:
            out["fatal"] = self.fatal
        if isinstance(getattr(self.sink, "errors", None), list):
            out["errors"] = list(self.sink.errors)
        if getattr(self.sink, "warnings", None):
            out["warnings"] = list(self.sink.warnings)
        return out
