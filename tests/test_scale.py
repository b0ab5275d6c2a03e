"""Scale targets of issue 4, as bounded process runs (numbers in bench/swarm_service.py).

- ``cslam up --scenario paper-square --pace 10`` runs the full 4500 steps (11.25 s of
  paced world time) to completion: exit 0, metrics.json with 4500 steps, every robot's
  final status at step 4500 with nothing rejected.
- swarm-8 at ``--pace realtime`` for a bounded 400 steps (10 s): every robot's
  ``Status.lag_s`` sampled every 0.25 s stays under 0.5 s of sim time, and a cold
  ``cslam status --json`` against the running swarm answers for all 8 robots (its wall
  time is asserted under a loose 5 s on CI; the 2 s target is measured by the bench).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import harness as H  # noqa: E402
from bench import swarm_service as B  # noqa: E402


@pytest.mark.slow
def test_paper_square_pace_10_completes(tmp_path):
    out = tmp_path / "up"
    p = subprocess.run(H.CLI + ["up", "--scenario", "paper-square", "--pace", "10", "--out", str(out),
                                "--no-plots", "--no-progress", "--timeout", "150"],
                       capture_output=True, text=True, timeout=200, cwd=str(H.REPO))
    assert p.returncode == 0, p.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 4500
    status = json.loads((out / "status.json").read_text())
    assert set(status) == {"r1", "r2"}
    for rid, st in status.items():
        assert st["step"] == 4500, rid
        assert sum(st["rejected"].values()) == 0, (rid, st["rejected"])
    pub = H.world_publish_time((out / "logs" / "world.log").read_text())
    assert pub is not None and pub >= 4500 * 0.025 / 10 * 0.99  # it was paced, not rushed


@pytest.mark.slow
def test_swarm8_realtime_lag_bounded(tmp_path):
    r = B.realtime_lag(tmp_path, steps=400, status_samples=1)
    print(json.dumps(r))
    assert all(v["n"] >= 5 for v in r["per_robot"].values()) and len(r["per_robot"]) == 8, r
    assert r["lag_max_s"] < 0.5, r
    assert r["cold_status_complete"] == "1/1", r
    assert r["cold_status_s"][0] < 5.0, r
