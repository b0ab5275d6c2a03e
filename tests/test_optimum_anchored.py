"""The unknown-starts floor ``optimum_anchored``: only the anchor's start is known, the others' are estimated."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.core.motion import BicycleModel
from swarm.core.metrics import map_errors
from swarm.report.summary import scenario_optimum
from swarm.run.optimum import linked_robots, optimum_anchored, optimum_from_frames, scenario_frames
from swarm.run.optimum_graph import SolveOptions
from tests.test_optimum import SEED, small_scenario

pytest.importorskip("gtsam")

OPTIONS = SolveOptions(marginals=False)


def _solve(shift_b: np.ndarray) -> tuple[dict, dict]:
    """(anchored, known-starts) solutions of the small scenario with b's start moved by shift_b (3,)."""
    sc = small_scenario()
    frames, _ = scenario_frames(sc, SEED)
    starts = {r.id: r.start + (shift_b if r.id == "b" else 0.0) for r in sc.robots}
    motion = BicycleModel(sc.params.wheelbase)
    return (optimum_anchored(frames, starts, sc.params, motion, OPTIONS),
            optimum_from_frames(frames, starts, sc.params, motion, OPTIONS))


def test_a_free_start_leaves_the_anchored_map_where_the_data_puts_it():
    """Moving b's start by (0.3 m, -0.2 m, 0.02 rad) moves the known-starts optimum (b's tight prior
    drags the map) but not the map anchored at a, where b's start is estimated from the data."""
    anchored, known = _solve(np.zeros(3))
    anchored_moved, known_moved = _solve(np.array([0.3, -0.2, 0.02]))
    assert np.abs(known_moved["optimum"].xy - known["optimum"].xy).max() > 0.02
    assert np.abs(anchored_moved["a"].xy - anchored["a"].xy).max() < 1e-4
    b_start = anchored["a"].poses["b"][0]  # estimated, not given: near b's true start
    assert np.hypot(*(b_start[:2] - small_scenario().robots[1].start[:2])) < 0.5


def test_each_anchor_holds_its_own_start_and_the_block_averages_the_anchors():
    sc = dataclasses.replace(small_scenario(), known_starts=False)
    anchored, _ = _solve(np.zeros(3))
    for rid, res in anchored.items():
        start = next(r.start for r in sc.robots if r.id == rid)
        assert np.allclose(res.poses[rid][0], start, atol=1e-2)
    blocks = scenario_optimum(sc, SEED)
    per = {r: map_errors(m.ids, m.xy, sc.landmarks)["landmark_rmse_m"] for r, m in anchored.items()}
    got = blocks["optimum_anchored"]
    assert set(got["robots"]) == {"a", "b"}
    assert got["landmark_rmse_m"] == pytest.approx(np.mean(list(per.values())), rel=1e-6)
    assert "optimum_anchored" not in scenario_optimum(small_scenario(), SEED)


def test_robots_that_share_too_few_landmarks_are_left_out_of_an_anchor_graph():
    sc = small_scenario()
    frames, _ = scenario_frames(sc, SEED)
    shared = {int(j) for f in frames["a"] for j in f.ids} & {int(j) for f in frames["b"] for j in f.ids}
    assert len(shared) >= 2
    assert linked_robots(frames, "a") == ["a", "b"]
    assert linked_robots(frames, "b", min_shared=len(shared) + 1) == ["b"]
    early = {r: fs[:10] for r, fs in frames.items()}  # one common landmark (id 8): no frame fixed yet
    assert len({int(j) for f in early["a"] for j in f.ids} & {int(j) for f in early["b"] for j in f.ids}) == 1
    alone = optimum_anchored(early, {r.id: r.start for r in sc.robots}, sc.params,
                             BicycleModel(sc.params.wheelbase), OPTIONS)
    assert set(alone["a"].poses) == {"a"} and set(alone["b"].poses) == {"b"}


def test_a_dataset_run_with_unknown_starts_gets_the_anchored_floor():
    """The MRCLAM slice (15 s, five robots): one anchored map per robot, each holding at least the
    landmarks the robot saw itself (r1 sees none in the slice, so its graph is r1 alone and empty);
    known starts get none."""
    from pathlib import Path

    from sim.dataset_plan import plan
    from swarm.report.summary import dataset_optimum

    p = plan(Path(__file__).parent / "data" / "mrclam_slice")
    assert "optimum_anchored" not in dataset_optimum(p)
    blocks = dataset_optimum(p.with_known_starts(False))
    robots, solo = blocks["optimum_anchored"]["robots"], blocks["optimum_solo"]["robots"]
    assert set(robots) == set(p.scenario.robot_ids())
    assert all(robots[r]["landmarks"] >= solo[r]["landmarks"] for r in robots)
    assert robots["r1"]["landmarks"] == solo["r1"]["landmarks"] == 0
    seen = [b["landmark_rmse_m"] for r, b in robots.items() if solo[r]["landmarks"] > 0]
    assert len(seen) == 4 and np.all(np.isfinite(seen))
    assert blocks["optimum_anchored"]["landmark_rmse_m"] == pytest.approx(np.mean(seen))
