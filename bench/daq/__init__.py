"""DAQ (SPEC 8, 15): the 20 Hz logger with the 1 Hz analyser group, MDF4/CSV writers, run folders."""

from .logger import ANALYZER_CHANNELS, DEFAULT_CHANNELS, DaqLogger, LoggerParams
from .run_folder import (
    check_experiment_name,
    make_run_dir,
    package_versions,
    read_run_json,
    write_run_json,
)
from .writers import CsvWriter, Layout, Mdf4Writer, writer_for

__all__ = [
    "ANALYZER_CHANNELS",
    "DEFAULT_CHANNELS",
    "CsvWriter",
    "DaqLogger",
    "Layout",
    "LoggerParams",
    "Mdf4Writer",
    "check_experiment_name",
    "make_run_dir",
    "package_versions",
    "read_run_json",
    "write_run_json",
    "writer_for",
]
