"""What a run is asked to do: :class:`RunConfig`, one frozen record (``bench run``'s options).

``bench.runner.run_experiment(params, config)`` takes it; the CLI, ``bench.run(...)``, the sweeps
and scripts build it, usually with :meth:`RunConfig.from_options` from the options' flat names
(``out``, ``speed``, ``dt_s``, ``rate_Hz``, ``duration_s``, ``can``, ``xcp``, ...). The run's own
fields (folder, pace, step, logging rate, duration, real-time settings) are read by the runner;
each run extension (bench.extensions) has its entry here and reads it itself. Nothing here checks
a value: the runner and the extensions do, before anything is written.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable


@dataclass(frozen=True)
class RealtimeOptions:
    """The loop thread's real-time settings where permitted (bench.rt; recorded in run.json)."""

    priority: int | None = None  # SCHED_FIFO priority (--rt-priority)
    cpu: int | None = None  # CPU affinity (--cpu)
    lock_memory: bool = False  # mlockall (--lock-memory)


@dataclass(frozen=True)
class CanOptions:
    """The CAN bridge (bench.can.extension): ``--can INTERFACE[:CHANNEL]`` and ``--can-bitrate``."""

    interface: str | None  # None with a bit rate or a key: an error (the bit rate of no interface)
    bitrate: int | None = None
    key: Path | str | None = None  # a key file: commands must carry its MAC (bench.can.secoc, --can-key)


@dataclass(frozen=True)
class XcpOptions:
    """The XCP slave (bench.xcp.server): ``--xcp udp[:PORT]|udp:HOST:PORT|can`` and ``--xcp-key``."""

    spec: str | None  # None with a seed & key: an error (it locks no slave)
    seed_key: Any = None  # a bench.xcp.seedkey plug-in: calibration locked until UNLOCK
    on_listen: Callable[[Any], None] | None = None  # called with the XcpServer once it listens
    allow_remote: bool = False  # an address other than loopback is allowed (--xcp-allow-remote)


@dataclass(frozen=True)
class AkOptions:
    """The analyser and sampler over AK telegrams (bench.ak.server): ``--ak tcp[:PORT]|tcp:HOST:PORT``."""

    spec: str
    on_listen: Callable[[Any], None] | None = None  # called with the AkServer once it listens


@dataclass(frozen=True)
class RunConfig:
    """One run's options (``bench run``'s, by their library names)."""

    out: Path | str | None = None  # the run folder (None: logs_root/<UTC time stamp>-<experiment>/)
    logs_root: Path | str = "logs"
    speed: str | float = "fast"  # fast, realtime or a factor
    dt_s: float = 1e-3  # the physics step
    rate_Hz: float | None = None  # the logging rate (None: daq.rate_Hz)
    duration_s: float | None = None  # simulated seconds (None: experiment.duration_s)
    overwrite: bool = False  # an `out` folder holding an earlier run is cleared first
    write_files: bool = True  # False: no run folder, no files (sweeps, tests)
    status: bool = False  # the status line on stderr (bench.status)
    realtime: RealtimeOptions = field(default_factory=RealtimeOptions)
    catch_up: str = "burst"  # a late real-time loop: burst (run the late steps) or skip (bench.loop)
    # the run extensions' entries (bench.extensions): None / "off" = not asked for
    can: CanOptions | None = None
    xcp: XcpOptions | None = None
    ak: AkOptions | None = None
    rerun: str = "off"  # save, a viewer URL, or off
    replay_calibration: Path | str | list | None = None  # a run folder (or its calibration events)

    @classmethod
    def from_options(cls, *, out: Path | str | None = None, logs_root: Path | str = "logs",
                     speed: str | float = "fast", dt_s: float = 1e-3, rate_Hz: float | None = None,
                     duration_s: float | None = None, can: str | None = None, can_bitrate: int | None = None,
                     rerun: str = "off", write_files: bool = True, overwrite: bool = False, status: bool = False,
                     rt_priority: int | None = None, cpu: int | None = None, lock_memory: bool = False,
                     xcp: str | None = None, xcp_seed_key: Any = None,
                     replay_calibration: Path | str | list | None = None,
                     on_xcp: Callable[[Any], None] | None = None, ak: str | None = None,
                     on_ak: Callable[[Any], None] | None = None, xcp_allow_remote: bool = False,
                     can_key: Path | str | None = None, catch_up: str = "burst") -> RunConfig:
        """The configuration from the options' flat names (``bench.run``'s keywords; ``can`` and
        ``can_bitrate`` make ``can``, ``xcp``, ``xcp_seed_key`` and ``on_xcp`` make ``xcp``, ``ak`` and
        ``on_ak`` make ``ak``)."""
        return cls(out=out, logs_root=logs_root, speed=speed, dt_s=dt_s, rate_Hz=rate_Hz, duration_s=duration_s,
                   overwrite=overwrite, write_files=write_files, status=status,
                   realtime=RealtimeOptions(rt_priority, cpu, lock_memory),
                   catch_up=catch_up,
                   can=(None if can is None and can_bitrate is None and can_key is None
                        else CanOptions(can, can_bitrate, can_key)),
                   xcp=(None if xcp is None and xcp_seed_key is None
                        else XcpOptions(xcp, xcp_seed_key, on_xcp, xcp_allow_remote)),
                   ak=None if ak is None else AkOptions(ak, on_ak), rerun=rerun,
                   replay_calibration=replay_calibration)

    def run_record(self, rate_Hz: float, duration_s: float) -> dict[str, Any]:
        """run.json's ``configuration.run`` as the run starts (an extension adds to it or fills
        its own entry: ``can`` the interface described once it was opened)."""
        return {"speed": str(self.speed), "dt_s": self.dt_s, "rate_Hz": rate_Hz, "requested_duration_s": duration_s,
                "duration_from": "--duration" if self.duration_s is not None else "experiment.duration_s",
                "can": None, "rerun": self.rerun}


# the flat option names from_options takes (bench.run's keywords, its error messages)
OPTION_NAMES: tuple[str, ...] = tuple(inspect.signature(RunConfig.from_options).parameters)
