"""The CAN bridge of a run as a run extension (bench.run_extension): ``--can`` (SPEC 10).

Checked before anything is written: the interface spec and bit rate, the bus opened once and
closed (bench.can.interfaces.open_check); run.json records what was opened
(``configuration.run.can``, with ``settings``: the keys of the bench's live settings, whose index
is the setting id of ``cmd_set_setting``). Open: the bridge on that bus with its BLF log in the run folder
(can.blf); before each physics step the commands received are applied to the bench; a loop
task at the physics rate publishes the status frames. Close: the bridge's health and receive
statistics in run.json (``sinks.can``). XCP on CAN (bench.xcp.server) uses :attr:`CanBus.bridge`.
"""

from __future__ import annotations

from typing import Mapping

from bench.can.bridge import CanBridge
from bench.can.interfaces import open_check
from bench.config import ConfigError
from bench.loop import Task
from bench.run_extension import Opened, Report, RunContext, RunExtension


class CanBus(RunExtension):
    name = "can"

    def __init__(self) -> None:
        self.can_config = None
        self.bridge: CanBridge | None = None

    def check(self, run: RunContext) -> None:
        opts = run.config.can
        if opts.interface is None:
            raise ConfigError(f"--can-bitrate {opts.bitrate}: needs --can (the interface it is the bit rate of)")
        self.can_config = open_check(opts.interface, opts.bitrate)  # bad spec, bit rate or an interface that cannot open
        # the ids of cmd_set_setting: the bench's live settings in declared order
        run.run_record["can"] = {**self.can_config.describe(), "settings": [s.key for s in run.bench.live_settings]}

    def open(self, run: RunContext) -> Opened:
        bench = run.bench
        self.bridge = bridge = CanBridge(self.can_config,
                                         blf_path=run.run_dir / "can.blf" if run.run_dir is not None else None,
                                         settings=bench.live_settings)
        bridge.open()
        control = bench.control

        def poll(t_s: float) -> None:
            for cmd in bridge.poll(t_s):
                bench.apply_command(cmd, t_s)

        def publish(t: float, s: Mapping[str, float]) -> None:  # (the throttle's source is the CAN status too)
            bridge.publish(t, {**s, "throttle.source": float(control.state.source)})

        return Opened(tasks=[Task("can", run.dt_s, publish)], before_step=poll)

    def close(self, run: RunContext, outcome: str) -> Report | None:
        if self.bridge is None:
            return None
        self.bridge.close()
        return Report(sinks={"can": {**self.bridge.health, "stats": self.bridge.stats()}})

    def status_values(self) -> Mapping[str, float]:
        b = self.bridge
        return {} if b is None else {**b.health, "can.tx_frames": b.tx_frames}
