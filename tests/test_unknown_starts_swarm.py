"""Unknown starts over Zenoh: ``cslam up --pace lockstep --unknown-starts`` equals ``simulate`` (real
processes on tcp/127.0.0.1, explicit free ports, multicast scouting off: ``cslam up`` does this).

Local maps bit for bit; fused maps within 1e-6 m (the known, unexplained difference of
``tests/test_swarm_nodes.py``); metrics.json's alignment blocks equal simulate's (the robots send
their alignment reports in their results). The robots align by ids (``cslam up`` has no --association).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from sim.scenario import scenario_from_dict
from swarm.report.alignment import alignment_metrics
from swarm.run.simulate import simulate
from tests.test_swarm_nodes import _kill_all
from tests.test_unknown_starts import SEED, close_pair

CLI = [sys.executable, "-m", "swarm.cli.main"]


def test_up_lockstep_unknown_starts_equals_simulate(tmp_path):
    path, out = tmp_path / "close.json", tmp_path / "up"
    path.write_text(json.dumps(close_pair(known=True)))  # --unknown-starts makes it unknown
    proc = subprocess.Popen(CLI + ["up", "--scenario", str(path), "--seed", str(SEED), "--pace", "lockstep",
                                   "--unknown-starts", "--fusion", "mp,tmp", "--out", str(out), "--no-plots",
                                   "--no-progress", "--timeout", "150"], stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=200)
    finally:
        _kill_all([proc])
    assert proc.returncode == 0, err
    res = simulate(scenario_from_dict(close_pair()), SEED, ["mp", "tmp"])
    assert res.alignment["r1"]["pairs"]["r1->r2"]["accepted_step"] is not None
    got = np.load(out / "maps.npz")
    for rid, m in res.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], m.ids)
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy)  # bit for bit
    for method, per in res.final_fused.items():
        for rid, f in per.items():
            assert f.robots == ("r1", "r2")  # aligned, so fused
            assert np.array_equal(got[f"fused_{method}_{rid}_ids"], f.ids)
            np.testing.assert_allclose(got[f"fused_{method}_{rid}_xy"], f.positions, rtol=0, atol=1e-6)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["known_starts"] is False and "alignment_note" not in metrics
    want = alignment_metrics(res)  # the robots' alignment reports travel in their RobotResults
    for key in ("alignment", "wrong_alignments", "alignments_outside_target", "alignment_cycle_failures"):
        assert metrics[key] == want[key], key
    assert metrics["first_fused_step"]["r1-r2"] >= res.alignment["r1"]["pairs"]["r1->r2"]["accepted_step"]
