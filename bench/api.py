"""``bench`` as a library (SPEC 17): run an experiment, load a run folder.

    import bench

    run = bench.run("step_up", overrides={"engine.wall_wetting.tau_s": 0.5}, out="logs/tau05")
    run.outcome, run.summary["lambda_max"]
    df = run.to_dataframe()            # measurement.csv as a pandas DataFrame, index time_s
    again = bench.load_run(run.run_dir)

``run`` takes what ``bench run`` takes (an experiment name or TOML path, ``--set`` style
``overrides`` as a mapping, parameter files, and the run options by their library names:
``bench.run_config.RunConfig.from_options``) and returns a :class:`Run`. Bad input raises ``bench.config.ConfigError`` before anything
is written.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from bench import signals as catalogue
from bench.config import ConfigError
from bench.daq.run_folder import run_status
from bench.params import load_params
from bench.run_config import OPTION_NAMES, RunConfig
from bench.runner import run_experiment


@dataclass
class Run:
    """A run folder and what its run.json says."""

    run_dir: Path
    experiment: str
    outcome: str  # completed | interrupted | failed | running | killed
    reason: str | None
    summary: dict[str, Any] = field(default_factory=dict)
    loop: dict[str, Any] = field(default_factory=dict)
    bag: dict[str, Any] | None = None
    info: dict[str, Any] = field(default_factory=dict, repr=False)  # the whole run.json

    @property
    def files(self) -> list[str]:
        return sorted(p.name for p in self.run_dir.iterdir())

    def to_dataframe(self):
        """measurement.csv as a pandas DataFrame indexed by ``time_s`` (empty cells are NaN);
        ``df.attrs["units"]``: each column's unit (and the index's) from the signal catalogue."""
        import pandas as pd  # (pandas on first use: ``import bench`` and a run do not load it)

        path = self.run_dir / "measurement.csv"
        if not path.is_file():
            raise ConfigError(f"{self.run_dir}: no measurement.csv (daq.files of this run: "
                              f"{self.info.get('configuration', {}).get('daq', {}).get('files')})")
        df = pd.read_csv(path, index_col="time_s")
        unit_of = {s.name: s.unit for s in catalogue.SIGNALS}
        df.attrs["units"] = {"time_s": "s", **{c: unit_of[c] for c in df.columns if c in unit_of}}
        return df


def _plain(value: Any) -> Any:
    """A numpy scalar (``np.float32(0.5)``, ``np.int64(20)``, ``np.bool_``) as the Python number it holds."""
    return value.item() if isinstance(value, np.generic) else value


def _flat_overrides(overrides: Any) -> dict[str, Any]:
    """``overrides`` as dotted keys: a mapping of ``--set`` keys to values, where a mapping value is a
    table (``{"engine": {"wall_wetting": {"tau_s": 0.5}}}`` is ``engine.wall_wetting.tau_s``)."""
    if overrides is None:
        return {}
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"bench.run: overrides must be a mapping of --set keys to values, e.g. "
                          f"{{'engine.wall_wetting.tau_s': 0.5}}; got {type(overrides).__name__} {overrides!r:.80}")
    out: dict[str, Any] = {}

    def walk(prefix: str, table: Mapping) -> None:
        for k, v in table.items():
            if not isinstance(k, str) or not k:
                raise ConfigError(f"bench.run: overrides: key {k!r} is not a --set key (a non-empty string)")
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, Mapping):
                walk(key, v)
            else:
                out[key] = _plain(v)

    walk("", overrides)
    return out


def _path_arg(what: str, value: Any) -> Path:
    if not isinstance(value, (str, os.PathLike)):
        raise ConfigError(f"bench.run: {what} must be a path (str or pathlib.Path); got {type(value).__name__} "
                          f"{value!r:.80}")
    return Path(value)


def _format_override(key: str, value: Any) -> str:
    value = _plain(value)
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value)  # a TOML basic string
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(json.dumps(v) if isinstance(v, str) else repr(v) for v in value) + "]"
    else:
        text = repr(value)
    return f"{key}={text}"


def run(experiment: str = "tes_rising", overrides: Mapping[str, Any] | None = None, *,
        params_files: Iterable[str | Path] = (), out: str | Path | None = None, **options: Any) -> Run:
    """Run an experiment and return its :class:`Run`; ``options`` are ``bench run``'s by their
    library names (``speed``, ``dt_s``, ``rate_Hz``, ``duration_s``, ``can``, ``rerun``,
    ``logs_root``, ...: ``bench.run_config.RunConfig.from_options``) and ``sinks``,
    ``stop_event``, ``parts`` of ``bench.runner.run_experiment``."""
    if not isinstance(experiment, (str, os.PathLike)):
        raise ConfigError(f"bench.run: experiment must be a shipped experiment's name or a TOML file's path; got "
                          f"{type(experiment).__name__} {experiment!r:.80}")
    if isinstance(params_files, (str, os.PathLike)):  # one file, not the characters of its name
        params_files = [params_files]
    params_files = [_path_arg("params_files entry", f) for f in params_files]
    if out is not None:
        out = _path_arg("out", out)
    options = {k: _plain(v) for k, v in options.items()}
    flat = _flat_overrides(overrides)
    allowed = [n for n in OPTION_NAMES if n not in ("out", "write_files")] + list(RUN_KEYWORDS)
    if "write_files" in options:
        raise ConfigError("bench.run: write_files is not an option of bench.run (its Run is a run folder); use "
                          "bench.runner.run_experiment(params, RunConfig(write_files=False)) for a run without files")
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"bench.run: unknown option(s) {', '.join(unknown)}; the options are {', '.join(allowed)}")
    sets = [_format_override(k, v) for k, v in flat.items()]
    params = load_params(str(experiment), sets, [str(f) for f in params_files])
    keywords = {k: options.pop(k) for k in RUN_KEYWORDS if k in options}
    res = run_experiment(params, RunConfig.from_options(out=out, **options), **keywords)
    return load_run(res.run_dir)


RUN_KEYWORDS = ("extensions", "sinks", "stop_event", "parts")  # bench.run's options that are run_experiment's keywords


def load_run(path: str | Path) -> Run:
    """The run in folder ``path`` (a run folder with run.json). A run left ``running`` by a process
    that is gone is reported ``killed``."""
    if not isinstance(path, (str, os.PathLike)):
        raise ConfigError(f"bench.load_run: path must be a run folder's path (str or pathlib.Path); got "
                          f"{type(path).__name__} {path!r:.80}")
    path = Path(path)
    meta = path / "run.json"
    if not meta.is_file():
        raise ConfigError(f"{path}: not a run folder (no run.json)")
    try:
        info = json.loads(meta.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{meta}: cannot read run.json ({e})") from None
    outcome, reason = info.get("outcome", "unknown"), info.get("reason")
    try:
        outcome, reason = run_status(path)
    except (ImportError, AttributeError):
        pass
    bag = None
    if (path / "bag.json").is_file():
        try:
            bag = json.loads((path / "bag.json").read_text())
        except (OSError, ValueError):
            bag = None
    return Run(run_dir=path, experiment=str(info.get("experiment", "")), outcome=outcome, reason=reason,
               summary=dict(info.get("summary") or {}), loop=dict(info.get("loop") or {}), bag=bag, info=info)
