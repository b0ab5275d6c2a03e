"""``--param NAME=VALUE`` (``swarm.cli.run_params``): typed, validated overrides of the run's Params."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from swarm.cli.errors import UsageError
from swarm.cli.run_params import parse_params, with_params
from swarm.core.params import Params


def test_values_take_the_field_types_and_the_last_of_a_name_wins():
    got = parse_params(["sigma_g=0.06", "particles=300", " sigma_g = 0.05 "])
    assert got == {"sigma_g": 0.05, "particles": 300} and isinstance(got["particles"], int)
    p = with_params(Params(), ["sigma_g=0.06", "particles=30"])
    assert (p.sigma_g, p.particles, p.sigma_v) == (0.06, 30, Params().sigma_v)
    assert with_params(Params(), []) == Params()


@pytest.mark.parametrize("item, message", [
    ("sigma_g", "expected NAME=VALUE"), ("=1", "expected NAME=VALUE"), ("sigma_g=", "expected NAME=VALUE"),
    ("sigma_x=1", "unknown parameter 'sigma_x'"), ("particles=1.5", "takes an integer"),
    ("sigma_g=abc", "takes a number"), ("sigma_g=inf", "must be finite"), ("sigma_g=-0.1", "must be >= 0"),
    ("neff_ratio=2", "neff_ratio"), ("particles=0", "integer >= 1"),
])
def test_bad_items_are_usage_errors_that_name_the_problem(item, message):
    with pytest.raises(UsageError, match=message):
        with_params(Params(), [item])


def test_simulate_runs_with_the_given_params_and_records_them(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "swarm.cli.main", "simulate", "--scenario", "paper-square", "--steps", "200",
           "--no-plots", "--no-progress", "--fusion", "mp", "--out", str(out), "--param", "particles=20",
           "--param", "sigma_r=0.2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["particles"] == 20 and metrics["params"]["sigma_r"] == 0.2
    bad = subprocess.run(cmd[:-2] + ["--param", "sigma_r=-1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "parameter 'sigma_r' must be >= 0" in bad.stderr
