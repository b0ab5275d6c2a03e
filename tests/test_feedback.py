"""Feedback (swarm.core.feedback): covariance intersection of the fused map into the filters,
the same in one process and over Zenoh in lockstep."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from sim.scenario import load_scenario_file
from swarm.core.feedback import ci_shift, honest_covariances
from swarm.core.fusion.rules import RULES
from swarm.core.fusion.types import FusionParams, RobotMap, local_estimates
from swarm.run.simulate import simulate
from test_resilience_support import trio

CLI = [sys.executable, "-m", "swarm.cli.main"]


def _map(robot: str, centres: np.ndarray, rng, first_seen: int = 100, n: int = 20) -> RobotMap:
    pos = centres[:, None, :] + rng.normal(0, 0.05, size=(len(centres), n, 2))
    return RobotMap(robot, np.full(n, 1 / n), np.arange(len(centres)), pos.astype(np.float32),
                    np.tile(np.eye(2, dtype=np.float32) * 1e-3, (len(centres), 1, 1)),
                    np.full(len(centres), first_seen))


def test_the_shift_moves_own_estimates_toward_the_fused_ones_and_no_further():
    rng = np.random.default_rng(3)
    truth = rng.uniform(-20, 20, size=(6, 2))
    own = _map("r1", truth + [1.0, 0.0], rng)
    peer = _map("r2", truth, rng)
    fused = RULES["robust"]([own, peer], FusionParams())
    ids, shift = ci_shift(own, {"r1": own, "r2": peer}, fused, FusionParams())
    assert list(ids) == list(range(6))
    gap = fused.positions - local_estimates(own)  # where the fused map is, from us
    frac = np.einsum("ij,ij->i", shift, gap) / np.einsum("ij,ij->i", gap, gap)
    assert np.all(frac > 0.2) and np.all(frac < 1.0 + 1e-9)  # toward it, never past it
    same, _ = ci_shift(own, {"r1": own}, RULES["robust"]([own], FusionParams()), FusionParams())
    assert len(same) == 0  # a landmark only we fused: nothing to fold back


def test_honest_covariance_grows_with_first_observation_time():
    rng = np.random.default_rng(4)
    early, late = _map("r1", np.zeros((1, 2)), rng, 10), _map("r1", np.zeros((1, 2)), rng, 4000)
    p = FusionParams()
    assert np.trace(honest_covariances(late, p)[0]) > 10 * np.trace(honest_covariances(early, p)[0])


@pytest.mark.parametrize("feedback", ["ci", "smooth"])
def test_feedback_changes_the_local_maps_and_up_lockstep_equals_simulate(tmp_path, feedback):
    path = trio(tmp_path / "trio.json", 400)
    sc = load_scenario_file(path)
    ref = simulate(sc, 5, ["mp", "robust"], feedback=feedback)
    off = simulate(sc, 5, ["mp", "robust"])
    assert any(not np.array_equal(ref.final_local[r].xy, off.final_local[r].xy) for r in ref.final_local)
    assert ref.extra["feedback"] == feedback and off.extra["feedback"] == "off"
    out = tmp_path / "up"
    proc = subprocess.run(CLI + ["up", "--scenario", str(path), "--seed", "5", "--pace", "lockstep", "--fusion",
                                 "mp,robust", "--feedback", feedback, "--out", str(out), "--no-plots", "--no-progress",
                                 "--timeout", "120"], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = np.load(out / "maps.npz")
    # The fused maps of the two paths agree to ~1e-6 m, not bit for bit (as without feedback:
    # tests/test_swarm_nodes.py); folded back, that is what the local maps may differ by.
    for rid, m in ref.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], m.ids), rid
        np.testing.assert_allclose(got[f"local_{rid}_xy"], m.xy, rtol=0, atol=1e-5, err_msg=rid)
    for rid, f in ref.final_fused["robust"].items():
        np.testing.assert_allclose(got[f"fused_robust_{rid}_xy"], f.positions, rtol=0, atol=1e-5)
