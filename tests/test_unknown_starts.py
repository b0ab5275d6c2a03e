"""Unknown starts (issue 14): robots start at their own origins and fuse through the transforms they find.

The scenario ``close_pair``: paper-square's r1, and r2 starting 10 m behind it on the loop
turned by -90 deg (start (0, 10, -pi/2)), so their maps overlap from the start and the
transform r1 <- r2 is accepted near step 480 (900 steps, ~3 s per run).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.designs import paper_square, route_from
from sim.scenario import ScenarioError, scenario_from_dict, scenario_to_dict
from sim.world import World
from swarm.core.align_swarm import robot_start_transform
from swarm.core.robot import FuseDue, MapOut, RobotCore
from swarm.report.alignment import true_transform
from swarm.report.summary import build_metrics
from swarm.run.setup import scenario_core
from swarm.run.simulate import simulate

SEED = 3
SLICE = Path(__file__).parent / "data" / "mrclam_slice"
CLI = [sys.executable, "-m", "swarm.cli.main"]


def close_pair(steps: int = 900, known: bool = False) -> dict:
    d = paper_square()
    start, wps = route_from(450.0)
    d["robots"][1].update(start=start, waypoints=wps)
    d.update(steps=steps, known_starts=known)
    return d


@pytest.fixture(scope="module")
def run():
    sc = scenario_from_dict(close_pair())
    res = simulate(sc, SEED, ["mp", "tmp"], association="nn")
    return sc, res, build_metrics(res, 0.0)


def test_the_scenario_key_and_its_errors():
    assert scenario_from_dict(close_pair()).known_starts is False
    assert scenario_from_dict(close_pair(known=True)).known_starts is True
    assert scenario_to_dict(scenario_from_dict(close_pair()))["known_starts"] is False
    with pytest.raises(ScenarioError, match="known_starts"):
        scenario_from_dict({**close_pair(), "known_starts": "no"})


def test_filters_start_at_their_origin_and_the_world_keeps_the_truth():
    sc = scenario_from_dict(close_pair())
    core = RobotCore(scenario_core(sc, 1, SEED), lambda: sc.landmarks, lambda: 0.0)
    assert np.array_equal(core.filter.pose_estimate(), np.zeros(3))
    assert np.allclose(World(sc, SEED).poses["r2"], [0.0, 10.0, -np.pi / 2])


def test_pairs_are_fused_only_once_aligned_and_evaluated_in_the_truth_frame(run):
    sc, res, m = run
    assert m["known_starts"] is False
    block = m["alignment"]
    assert set(block) == {"r1->r2", "r2->r1"}
    step = block["r1->r2"]["accepted_step"]
    assert step is not None and block["r2->r1"]["accepted_step"] == step
    assert m["wrong_alignments"] == 0 and block["r1->r2"]["error_m"] < 0.5 and block["r1->r2"]["error_deg"] < 1.0
    assert m["first_fused_step"]["r1-r2"] >= step  # they share landmarks from step ~4, fused only once aligned
    assert res.traj_est["r2"][0] == pytest.approx([0.0, 10.0, -np.pi / 2])  # the start, in the truth frame
    assert m["robots"]["r2"]["landmark_rmse_m"] < 1.0 and m["methods"]["mp"]["landmark_rmse_m"] < 1.0
    assert res.final_fused["mp"]["r2"].robots == ("r1", "r2")


def _delivered(sc, memo: bool, steps: int):
    """Both cores fed by hand; yields (step, r1's Fused, r2's Fused, memo) at every round."""
    cores = {r.id: RobotCore(scenario_core(sc, i, SEED, ("mp",)), lambda: sc.landmarks, lambda: 0.0)
             for i, r in enumerate(sc.robots)}
    world = World(sc, SEED)
    for _ in range(steps):
        frames, due = world.advance(), {}
        for rid, core in cores.items():
            for o in core.on_frame(frames[rid]):
                if isinstance(o, MapOut):
                    other = cores["r2" if rid == "r1" else "r1"]
                    other.on_peer_alive(rid, True)
                    other.on_peer_map(rid, o.step, o.summary)
                elif isinstance(o, FuseDue):
                    due[rid] = o
        if due:
            shared = {} if memo else None
            a, b = cores["r1"].fuse(due["r1"], shared), cores["r2"].fuse(due["r2"], shared)
            yield due["r1"].step, a, b, shared, cores


def test_the_memo_shares_searches_not_fused_maps_and_frames_agree():
    sc = scenario_from_dict(close_pair(640))
    with_memo, without = _delivered(sc, True, 640), _delivered(sc, False, 640)
    t_21 = true_transform({r.id: r.start for r in sc.robots}, "r2", "r1")
    aligned, searched = 0, 0
    for (step, a, b, memo, cores), (_, a2, b2, _, _) in zip(with_memo, without):
        assert np.array_equal(a.maps["mp"].positions, a2.maps["mp"].positions)
        assert np.array_equal(b.maps["mp"].positions, b2.maps["mp"].positions)
        assert a.maps["mp"] is not b.maps["mp"]
        searched += sum(k[0] == "align" for k in memo)  # one search of the pair for both robots
        assert sum(k[0] == "align" for k in memo) <= 1
        if a.peers:
            aligned += 1
            assert a.peers == ("r2",) and b.peers == ("r1",)
            t = cores["r2"].alignment.aligners[("r1", "r2")].accepted.transform.inverse()  # T_21 as r2 holds it
            assert np.allclose(t.apply(a.maps["mp"].positions), b.maps["mp"].positions, atol=1e-3)
            assert np.allclose(t.apply(np.zeros(2)), t_21.apply(np.zeros(2)), atol=1.0)
    assert aligned >= 3 and searched >= 3  # by id: searched from 8 shared landmarks on, 3 rounds to accept
    restored = RobotCore(scenario_core(sc, 0, SEED, ("mp",)), lambda: sc.landmarks, lambda: 0.0)
    restored.load_state_dict(cores["r1"].state_dict())
    assert restored.alignment.report() == cores["r1"].alignment.report()


def test_local_maps_are_in_the_robots_frame():
    sc = scenario_from_dict(close_pair(200))
    core = RobotCore(scenario_core(sc, 1, SEED), lambda: sc.landmarks, lambda: 0.0)
    world = World(sc, SEED)
    for _ in range(200):
        core.on_frame(world.advance()["r2"])
    m = core.filter.local_map()
    to_world = robot_start_transform(sc.robots[1].start)  # x_world = T(start) x_local
    assert len(m.ids) >= 3
    assert np.abs(to_world.apply(m.xy) - sc.landmarks[m.ids]).max() < 1.0
    assert np.abs(m.xy - sc.landmarks[m.ids]).min() > 5.0  # not in the world's frame


def test_cli_simulate_unknown_starts(tmp_path):
    out = tmp_path / "sim"
    proc = subprocess.run(CLI + ["simulate", "--scenario", "paper-square", "--steps", "200", "--unknown-starts",
                                 "--out", str(out), "--no-plots", "--no-progress", "--fusion", "mp"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["known_starts"] is False and m["alignment"]["r1->r2"]["accepted_step"] is None
    assert m["wrong_alignments"] == 0 and "mp" in m["shape_rmse_m"]


def test_dataset_unknown_starts_start_each_filter_at_its_own_origin(tmp_path):
    """MRCLAM with --unknown-starts: each core starts at (0, 0, 0) instead of the ground truth (ids =
    barcodes align the pairs); the run reports its alignment block (the test slice is too short for a
    pair to share the 8 landmarks a transform needs, so none is accepted here: docs/alignment.md has
    the whole run)."""
    from sim.dataset_plan import plan
    from swarm.run.setup import dataset_core

    p = plan(SLICE)
    known, unknown = dataset_core(p, 1, 1), dataset_core(p.with_known_starts(False), 1, 1)
    assert np.array_equal(known.start, p.scenario.robots[1].start) and np.abs(known.start).max() > 0.1
    assert np.array_equal(unknown.start, np.zeros(3)) and unknown.known_starts is False and known.known_starts
    out = tmp_path / "d"
    proc = subprocess.run(CLI + ["simulate", "--dataset", f"mrclam:{SLICE}", "--unknown-starts", "--out", str(out),
                                 "--no-plots", "--no-progress", "--fusion", "mp"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    ids = p.scenario.robot_ids()
    assert m["known_starts"] is False and set(m["alignment"]) == {f"{a}->{b}" for a in ids for b in ids if a != b}
    assert m["wrong_alignments"] == 0 and np.isfinite(m["methods"]["fastslam2"]["landmark_rmse_m"])


def test_cli_experiment_unknown_starts_records_alignment(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run(CLI + ["experiment", "--scenario", "paper-square", "--steps", "200", "--seeds", "1",
                                 "--jobs", "1", "--no-optimum", "--fusion", "mp", "--unknown-starts", "--out",
                                 str(out), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    header, row = (out / "records.csv").read_text().splitlines()[:2]
    cols = dict(zip(header.split(","), row.split(",")))
    assert cols["align.wrong"] == "0" and float(cols["align.accepted"]) == 0.0
