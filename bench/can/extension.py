"""The CAN bridge of a run as a run extension (bench.run_extension): ``--can`` (SPEC 10).

Checked before anything is written: the interface spec and bit rate, the bus opened once and
closed (bench.can.interfaces.open_check); run.json records what was opened
(``configuration.run.can``, with ``settings``: the keys of the bench's live settings, whose index
is the setting id of ``cmd_set_setting``). Open: the bridge on that bus with its BLF log in the run folder
(can.blf); before each physics step the commands received are applied to the bench; a loop
task at the physics rate publishes the status frames. Close: the bridge's health and receive
statistics in run.json (``sinks.can``); the frames it logged are kept for measurement.mf4's bus
logging (bench.can.mdf, written once the DAQ files are closed). XCP on CAN (bench.xcp.server)
uses :attr:`CanBus.bridge`.
"""

from __future__ import annotations

from typing import Mapping

from bench.can.bridge import CanBridge
from bench.can.interfaces import open_check
from bench.can.secoc import load_key
from bench.config import ConfigError
from bench.loop import Task
from bench.run_extension import Opened, Report, RunContext, RunExtension


class CanBus(RunExtension):
    name = "can"

    def __init__(self) -> None:
        self.can_config = None
        self.secoc = None  # the commands' key (bench.can.secoc), with --can-key
        self.bridge: CanBridge | None = None

    def check(self, run: RunContext) -> None:
        opts = run.config.can
        if opts.interface is None:
            if opts.key is not None:
                raise ConfigError("--can-key: needs --can (it authenticates the CAN commands)")
            raise ConfigError(f"--can-bitrate {opts.bitrate}: needs --can (the interface it is the bit rate of)")
        if opts.key is not None:
            self.secoc = load_key(opts.key)
        self.can_config = open_check(opts.interface, opts.bitrate)  # bad spec, bit rate or an interface that cannot open
        # the ids of cmd_set_setting: the bench's live settings in declared order
        run.run_record["can"] = {**self.can_config.describe(), "settings": [s.key for s in run.bench.live_settings]}

    def open(self, run: RunContext) -> Opened:
        bench = run.bench
        mf4 = run.run_dir is not None and "measurement.mf4" in run.params.daq.files
        self.bridge = bridge = CanBridge(self.can_config,
                                         blf_path=run.run_dir / "can.blf" if run.run_dir is not None else None,
                                         secoc=self.secoc, record_frames=mf4,  # (for bench.can.mdf)
                                         settings=bench.live_settings)
        bridge.open()
        control = bench.control

        def poll(t_s: float) -> None:
            for cmd in bridge.poll(t_s):
                bench.apply_command(cmd, t_s)

        def publish(t: float, s: Mapping[str, float]) -> None:  # (the throttle's source is the CAN status too)
            bridge.publish(t, {**s, "throttle.source": float(control.state.source)})

        return Opened(tasks=[Task("can", run.dt_s, publish)], before_step=poll, inputs={"can": bridge})

    def close(self, run: RunContext, outcome: str) -> Report | None:
        if self.bridge is None:
            return None
        self.bridge.close()
        return Report(sinks={"can": {**self.bridge.health, "stats": self.bridge.stats()}})

    def status_values(self) -> Mapping[str, float]:
        b = self.bridge
        return {} if b is None else {**b.health, "can.tx_frames": b.tx_frames}
