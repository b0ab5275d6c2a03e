"""Robot sightings through real processes: ``cslam up --dataset mrclam:SLICE --sightings`` in lockstep
equals the in-process replay with sightings (local maps bit for bit, fused maps within 1e-6 m), the
sightings change the maps (so the equality is not that of two runs ignoring them), and metrics.json
and each robot's Status say they were on."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.core.feedback import Feedback
from swarm.run.dataset import replay_plan
from sim.dataset_plan import plan

SLICE = Path(__file__).parent / "data" / "mrclam_slice"
CLI = [sys.executable, "-m", "swarm.cli.main"]
METHODS = ["mp", "robust"]


@pytest.fixture(scope="module")
def replays():
    p = plan(SLICE)
    return {on: replay_plan(p, METHODS, feedback=Feedback.CI, sightings=on) for on in (False, True)}


def test_sightings_change_the_maps_on_the_slice(replays):
    counts = replays[True].extra["sighting_counts"]
    assert counts["r2"]["applied"] > 20 and counts["r4"]["applied"] > 0  # r2 sees r1 / r3 / r5 on the slice
    assert not np.array_equal(replays[True].final_local["r2"].xy, replays[False].final_local["r2"].xy)


@pytest.mark.parametrize("sightings", [False, True])
def test_up_lockstep_with_feedback_equals_the_in_process_replay(tmp_path, replays, sightings):
    """Also the regression test of a hang: with feedback a dataset robot waited for its round before
    acknowledging its step, and its peers reach that round at later ticks (timed out at 80 s); and of a
    race: a peer's track taken after its summary was in ``peers``, where the fusion thread may already
    weigh the round without it (r4 applied 1 of 7 sightings in 1 run of ~7)."""
    ref, out = replays[sightings], tmp_path / "up"
    proc = subprocess.run(CLI + ["up", "--dataset", f"mrclam:{SLICE}", "--out", str(out), "--no-plots", "--no-progress",
                                 "--timeout", "80", "--pace", "lockstep", "--fusion", ",".join(METHODS),
                                 "--feedback", "ci"] + (["--sightings"] if sightings else []),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = np.load(out / "maps.npz")
    for rid, m in ref.final_local.items():
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy), rid  # bit for bit
    for method, per in ref.final_fused.items():
        for rid, f in per.items():
            np.testing.assert_allclose(got[f"fused_{method}_{rid}_xy"], f.positions, rtol=0, atol=1e-6)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sightings"] == ("on" if sightings else "off")
    extra = json.loads((out / "status.json").read_text())["r2"]["extra"]
    if sightings:
        assert extra["sightings_applied"] == ref.extra["sighting_counts"]["r2"]["applied"]
        assert metrics["sighting_counts"] == ref.extra["sighting_counts"]  # every robot, every outcome
        assert "sightings:" in proc.stdout  # the end-of-run summary says what became of them
    else:
        assert extra["sightings"] == "off" and "sighting_counts" not in metrics


@pytest.mark.parametrize("extra, why", [(["--unknown-starts"], "--sightings needs known starts"),
                                        (["--fusion", "none"], "--sightings needs a fusion rule")])
def test_sightings_where_they_cannot_work_are_a_usage_error(tmp_path, extra, why):
    proc = subprocess.run(CLI + ["simulate", "--scenario", "paper-square", "--sightings", "--out", str(tmp_path / "o")]
                          + extra, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and why in proc.stderr
    assert not (tmp_path / "o").exists()


def test_a_robot_restored_from_its_checkpoint_mid_run_goes_on_as_if_never_stopped(replays):
    """r2 (which holds waiting sightings and its peers' tracks) is pickled and rebuilt halfway through
    the in-process replay: every local map ends bit for bit as in the uninterrupted run."""
    import pickle

    from swarm.run.delivery import Delivery
    from swarm.run.setup import dataset_core, make_core

    p = plan(SLICE)
    sc = p.scenario

    def core(i):
        cfg = dataset_core(p, i, 1, METHODS, feedback=Feedback.CI, sightings=True)
        return make_core(cfg, lambda: sc.landmarks, lambda: 0.0)

    cores = {r.id: core(i) for i, r in enumerate(sc.robots)}
    delivery = Delivery(cores, None)
    for rid, c in cores.items():
        delivery.take(rid, c.begin())
    delivery.deliver()
    cursor = {rid: iter(fs) for rid, fs in p.frames.items()}
    for n, rid in enumerate(p.order):
        if n == len(p.order) // 2:
            assert cores["r2"].sightings.waiting.waiting or cores["r2"].sightings.waiting.tracks
            fresh = core(1)
            fresh.load_state_dict(pickle.loads(pickle.dumps(cores["r2"].state_dict())))
            cores["r2"] = fresh
        delivery.take(rid, cores[rid].on_frame(next(cursor[rid])))
        delivery.deliver()
    for rid, c in cores.items():
        assert np.array_equal(c.filter.local_map().xy, replays[True].final_local[rid].xy), rid


def test_up_lockstep_on_a_simulated_convoy_equals_simulate(tmp_path):
    """The simulated world's sightings (convoy-3) through real processes: local maps bit for bit."""
    from sim.builtins import load
    from swarm.run.simulate import simulate

    sc = load("convoy-3", 800, None)
    ref = simulate(sc, 1, METHODS, feedback=Feedback.CI, sightings=True)
    assert sum(c["applied"] for c in ref.extra["sighting_counts"].values()) > 100
    out = tmp_path / "up"
    args = ["--steps", "800", "--out", str(out), "--no-plots", "--no-progress", "--timeout", "80", "--pace", "lockstep",
            "--fusion", ",".join(METHODS), "--feedback", "ci", "--sightings"]
    proc = subprocess.run(CLI + ["up", "--scenario", "convoy-3", *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = np.load(out / "maps.npz")
    for rid, m in ref.final_local.items():
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy), rid
