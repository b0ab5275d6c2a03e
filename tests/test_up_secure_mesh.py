"""Robots that never meet say so, and secured swarms always mesh.

``swarm.report.summary.meetings`` turns a RunResult into ``never_fused`` pairs,
``isolated_robots`` and warning lines. The cause of secured paced runs whose robots never
saw each other (about 1 run in 7: both robots opened a gossip-found link to each other at
the same moment, and with user/password on Zenoh rejected both duplicates and never tried
again, eclipse-zenoh/zenoh#2577) is fixed in ``protocol.security.secure_config`` by the
``greater-zid`` autoconnect strategy; 10 secured ``cslam up --pace 1`` runs in a row must
all mesh. They run 200 steps (5 s), not 1500: the mesh forms (or not) in the first second, and
at pace 1 a round does not wait for peers' maps, so on a loaded machine 80 steps (two rounds)
sometimes ended before a robot had its peer's first map although the two had meshed.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim.builtins import load
from swarm.report.summary import build_metrics, meetings
from swarm.run.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
RUNS, STEPS = 10, 200


@pytest.fixture(scope="module")
def connected():
    """An in-process paper-square run (robots connected, no common landmark in 300 steps)."""
    return simulate(load("paper-square", 300), 1, ["mp"])


def _alone(res, *robots: str):
    """``res`` with the final fused maps of ``robots`` naming only themselves (as if alone)."""
    fused = {m: {r: (dataclasses.replace(f, robots=(r,)) if r in robots else f) for r, f in per.items()}
             for m, per in res.final_fused.items()}
    return dataclasses.replace(res, final_fused=fused)


def test_connected_robots_raise_no_warning(connected):
    assert connected.first_fused_step == {}  # nothing in common yet: the pair still met (union map)
    assert meetings(connected) == {"never_fused": [], "isolated_robots": [], "warnings": []}
    m = build_metrics(connected, 1.0)
    assert m["never_fused"] == [] and m["partial"] is False and m["lost_robots"] == []


def test_robots_alone_are_isolated_and_their_pair_never_fused(connected):
    got = meetings(_alone(connected, "r1", "r2"))
    assert got["never_fused"] == ["r1-r2"] and got["isolated_robots"] == ["r1", "r2"]
    assert got["warnings"] == [f"{r} fused no other robot's map in the whole run: no peer's map reached any of "
                               f"its fusion rounds" for r in ("r1", "r2")]
    one_way = meetings(_alone(connected, "r1"))  # r2 fused r1's map: the pair met
    assert one_way["never_fused"] == [] and one_way["isolated_robots"] == ["r1"]
    fused_once = meetings(dataclasses.replace(_alone(connected, "r1", "r2"), first_fused_step={"r1-r2": 40}))
    assert fused_once == {"never_fused": [], "isolated_robots": [], "warnings": []}


def test_secure_config_lets_only_the_greater_zid_autoconnect(tmp_path):
    from protocol.security import make_material, secure_config

    make_material(tmp_path, ["r1", "r2"])
    cfg = secure_config(tmp_path, "r1", "cslam")
    assert cfg["scouting/gossip/autoconnect_strategy"] == {"peer": {"to_peer": "greater-zid", "to_router": "always"}}


@pytest.mark.slow
def test_secured_paced_runs_always_mesh(tmp_path):
    from protocol.security import make_material

    make_material(tmp_path / "certs", ["r1", "r2"])
    env = dict(os.environ, PYTHONPATH=str(ROOT), CSLAM_RUNTIME_DIR=str(tmp_path / "registry"))
    env.pop("RUST_LOG", None)
    seen = []
    for i in range(RUNS):
        out = tmp_path / f"run{i}"
        proc = subprocess.run([sys.executable, "-m", "swarm.cli.main", "up", "--secure", str(tmp_path / "certs"),
                               "--pace", "1", "--steps", str(STEPS), "--out", str(out), "--no-plots",
                               "--no-progress", "--timeout", "120"], env=env, capture_output=True, text=True,
                              timeout=180)
        assert proc.returncode == 0, proc.stderr[-3000:]
        status = json.loads((out / "status.json").read_text())
        metrics = json.loads((out / "metrics.json").read_text())
        seen.append({r: s["peers_alive"] for r, s in status.items()})
        assert metrics["isolated_robots"] == [] and metrics["warnings"] == [], (i, seen[-1], proc.stderr[-2000:])
        assert "warning" not in proc.stderr
    assert all(s == {"r1": ["r2"], "r2": ["r1"]} for s in seen), seen
