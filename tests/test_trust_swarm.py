"""Peer trust as the robots run it: in-process and over Zenoh (``cslam up --pace lockstep``) the
same core excludes the same faulty peer at the same step; status and metrics show it."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sim.scenario import load_scenario_file
from swarm.report.summary import build_metrics
from swarm.run.simulate import simulate
from test_resilience_support import trio

CLI = [sys.executable, "-m", "swarm.cli.main"]
SHIFTED_R4 = [{"robot": "r4", "kind": "offset", "dx": 3.0, "dy": 0.0}]
ARCS = (0.0, 8.0, 16.0, 24.0)  # four robots close together: they share landmarks at once


@pytest.fixture
def quartet(tmp_path):
    return trio(tmp_path / "quartet.json", 400, SHIFTED_R4, ARCS)


def test_in_process_the_shifted_robot_is_excluded_by_all_three(quartet):
    """r4 publishes its map shifted 3 m: each honest robot excludes it (no honest peer is), and
    robust with trust keeps the fused map near the local maps while mp follows r4."""
    sc = load_scenario_file(quartet)
    m = build_metrics(simulate(sc, 5, ["mp", "robust"]), 0.0)
    per = m["trust"]["faulty_peers"]["r4"]
    assert sorted(per) == ["r1", "r2", "r3"] and all(v is not None for v in per.values())
    assert m["trust"]["false_exclusions"] == []
    local, fused = m["methods"]["fastslam2"]["landmark_rmse_m"], m["methods"]["robust"]["landmark_rmse_m"]
    assert fused <= 1.2 * local < m["methods"]["mp"]["landmark_rmse_m"]
    events = m["trust"]["events"]["r1"]
    assert [e["to"] for e in events if e["peer"] == "r4"][-1] == "excluded"
    assert all(e["peer"] != "r1" for e in events)


def test_experiment_records_count_exclusions(quartet):
    """``cslam experiment``'s per-seed record (swarm.report.seeds.run_seed) carries the trust figures."""
    from swarm.core.fusion.types import FusionParams
    from swarm.report.seeds import run_seed

    rec = run_seed(load_scenario_file(quartet), 5, ["robust"], FusionParams())
    assert rec["trust.false_exclusions"] == 0 and rec["trust.faulty_excluded"] == 1.0
    assert rec["trust.rounds_to_exclusion"] == 7.0  # r4 excluded at step 320, 7 rounds after the pairs first fused


@pytest.mark.slow
def test_up_lockstep_judges_like_simulate_and_shows_it(quartet, tmp_path):
    """The networked robots (with --feedback ci, which must use trust) make the same trust
    decisions as the in-process run, and status.json lists r4 as excluded."""
    sc = load_scenario_file(quartet)
    ref = build_metrics(simulate(sc, 5, ["mp", "robust"], feedback="ci"), 0.0)
    out = tmp_path / "up"
    proc = subprocess.run(CLI + ["up", "--scenario", str(quartet), "--seed", "5", "--pace", "lockstep", "--fusion",
                                 "mp,robust", "--feedback", "ci", "--out", str(out), "--no-plots", "--no-progress",
                                 "--timeout", "150"], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads((out / "metrics.json").read_text())
    assert got["trust"]["faulty_peers"] == ref["trust"]["faulty_peers"]
    assert got["trust"]["false_exclusions"] == [] and got["peer_trust"] == "on"
    want = {r: [(e["peer"], e["step"], e["to"]) for e in ev] for r, ev in ref["trust"]["events"].items()}
    assert {r: [(e["peer"], e["step"], e["to"]) for e in ev] for r, ev in got["trust"]["events"].items()} == want
    np.testing.assert_allclose(got["methods"]["robust"]["landmark_rmse_m"], ref["methods"]["robust"]["landmark_rmse_m"],
                               rtol=0, atol=1e-4)
    status = json.loads((out / "status.json").read_text())
    assert all("r4:excluded" in status[r]["extra"]["trust"] for r in ("r1", "r2", "r3"))
    maps = np.load(out / "maps.npz")  # robust's final maps name r4 too (weight 0), so the results keep them
    assert all(len(maps[f"fused_robust_{r}_ids"]) > 0 for r in ("r1", "r2", "r3"))
    assert "trust: faulty r4 excluded by 3/3 honest robots" in proc.stdout + proc.stderr
