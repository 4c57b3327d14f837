"""Parameter and experiment validation (README "--set ... nothing you set is silently dropped or
replaced"; SPEC 14, 17): a key the run never reads is an error naming what makes it moot, settings
that together ask for the impossible are errors naming the allowed range, and the messages say
what is allowed. Real files, the real CLI and real buses."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from pathlib import Path

import pytest

from bench.can.interfaces import open_check, parse_spec
from bench.cli.__main__ import main
from bench.config import ConfigError
from bench.experiments import shipped
from bench.hybrid.cycle import load_csv
from bench.hybrid.params import HybridParams
from bench.params import BenchParams, load_params

CYCLE_CSV = "time_s,speed_kmh\n0,0\n10,30\n20,0\n"



# ------------------------------------------------------------------ tables and values
def test_setting_one_key_of_a_table_keeps_the_benchs_defaults_for_its_other_keys():
    """The bench's servo stops at the closed plate (7 deg) and the series generator has its own ratings:
    a --set of another key of the table must not put the table class's own defaults back."""
    servo = load_params("stationary", ["servo.rate_limit_deg_per_s=300"]).servo
    assert servo == dataclasses.replace(BenchParams().servo, rate_limit_deg_per_s=300.0) and servo.travel_min_deg == 7
    em2 = load_params("cycle", ["hybrid.em2.max_power_W=9e4"]).hybrid.em2
    assert em2 == dataclasses.replace(HybridParams().em2, max_power_W=9e4) and em2.gear_ratio == 1.0


def test_a_list_key_given_a_word_shows_the_list_syntax():
    with pytest.raises(ConfigError, match=re.escape("daq.files: expected a list, got 'measurement.csv'; write a list "
                                                    "in brackets, e.g. [\"measurement.csv\"] (on the command line "
                                                    "quote it: --set 'daq.files=[\"measurement.csv\"]')")):
        load_params("step_up", ["daq.files=measurement.csv"])
