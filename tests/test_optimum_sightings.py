"""The batch optimum with robot sightings (``SolveOptions.sightings``): which poses a sighting joins
(``sighting_links``), and a robot that sees no landmark but is seen by one that does ends where it
truly was, far closer than its own odometry puts it."""
from __future__ import annotations

import numpy as np

from swarm.core.frames import Frame
from swarm.core.geometry import wrap_angle
from swarm.core.motion import UnicycleModel
from swarm.core.optimum import RobotTrack, sighting_links
from swarm.core.params import Params
from swarm.run.optimum_graph import SolveOptions
from swarm.run.optimum_solve import batch_map

LANDMARKS = np.array([[5.0, 0.0], [5.0, 5.0], [0.0, 6.0], [-2.0, 3.0]])
PARAMS = Params(sigma_v=0.05, sigma_g=0.05, sigma_r=0.05, sigma_b=0.01)
DT, STEPS = 0.1, 150


def _drive(start, u, rng, bias=np.zeros(2)) -> tuple[np.ndarray, np.ndarray]:
    """(true poses (STEPS + 1, 3), measured controls (STEPS, 2)) of a unicycle holding u (2,)."""
    model, poses = UnicycleModel(), [np.asarray(start, float)]
    for _ in range(STEPS):
        poses.append(model.move(poses[-1][None], u, DT)[0])
    return np.array(poses), np.tile(u + bias, (STEPS, 1)) + rng.normal(0, 0.01, (STEPS, 2))


def _rb(p: np.ndarray, q: np.ndarray, rng) -> np.ndarray:
    """Noisy range-bearing (2,) of point q (2,) from pose p (3,)."""
    d = q - p[:2]
    bearing = wrap_angle(np.arctan2(d[1], d[0]) - p[2] + rng.normal(0, 0.01))
    return np.array([np.hypot(*d) + rng.normal(0, 0.05), bearing])


def _tracks(seed: int = 4):
    """r1 sees the landmarks and r2 every 5th step; r2 sees nothing, and its odometry
    turns 0.1 rad/s too much."""
    rng = np.random.default_rng(seed)
    true1, u1 = _drive([0.0, 0.0, 0.0], np.array([0.3, 0.05]), rng)
    true2, u2 = _drive([0.0, 2.0, 0.0], np.array([0.3, 0.0]), rng, bias=np.array([0.0, 0.1]))
    f1, f2 = [], []
    for n in range(1, STEPS + 1):
        t = n * DT
        seen = n % 5 == 0
        z = np.array([_rb(true1[n], m, rng) for m in LANDMARKS]) if seen else np.zeros((0, 2))
        ids = np.arange(len(LANDMARKS)) if seen else np.zeros(0, np.int64)
        extra = {"robots_seen": ("r2",), "z_robots": _rb(true1[n], true2[n, :2], rng)[None]} if seen else {}
        f1.append(Frame("r1", n, t, DT, u1[n - 1], seen, z, ids, **extra))
        f2.append(Frame("r2", n, t, DT, u2[n - 1]))
    tracks = [RobotTrack("r1", true1[0], f1), RobotTrack("r2", true2[0], f2)]
    return tracks, true2


def test_links_join_the_sighting_frame_to_the_seen_robots_frame_before_it():
    tracks, _ = _tracks()
    links = sighting_links(tracks)
    assert len(links) == STEPS // 5 and {(s.a, s.b) for s in links} == {(0, 1)}
    assert all(s.row_a == s.row_b for s in links)  # same clock: r2's frame at the same time
    late = [RobotTrack("r2", tracks[1].start, tracks[1].frames[:50])]  # r2's frames stop at 5 s
    assert len(sighting_links([tracks[0]] + late)) == 10  # nothing after r2's last frame + 0.25 s


def test_a_robot_seen_by_a_peer_ends_where_it_truly_was():
    tracks, true2 = _tracks()
    res = batch_map(tracks, PARAMS, UnicycleModel(), SolveOptions(sightings=True, marginals=False))
    rows = np.arange(0, STEPS + 1, 5)  # r2's keyframes: its start and every sighted step
    assert np.array_equal(np.rint(res.times["r2"] / DT).astype(int), rows)
    err = np.linalg.norm(res.poses["r2"][:, :2] - true2[rows, :2], axis=1)
    dead = [np.asarray(tracks[1].start, float)]
    for f in tracks[1].frames:
        dead.append(UnicycleModel().move(dead[-1][None], f.control, f.dt)[0])
    drift = np.linalg.norm(np.array(dead)[rows, :2] - true2[rows, :2], axis=1)
    assert drift[-1] > 1.0 and err.max() < 0.25 * drift[-1]  # dead reckoning ~1.7 m off at the end
    plain = batch_map(tracks, PARAMS, UnicycleModel(), SolveOptions(marginals=False))
    assert plain.poses["r2"].shape == (1, 3)  # without sightings r2 has no keyframe but its start


def test_a_dataset_run_with_sightings_reports_their_optimum_beside_the_plain_one():
    from pathlib import Path

    from sim.dataset_plan import plan
    from swarm.report.summary import dataset_optimum

    blocks = dataset_optimum(plan(Path(__file__).parent / "data" / "mrclam_slice"), sightings=True)
    assert {"optimum", "optimum_solo", "optimum_sightings"} <= set(blocks)
    plain, seen = blocks["optimum"]["landmark_rmse_m"], blocks["optimum_sightings"]["landmark_rmse_m"]
    assert np.isfinite(seen) and seen != plain
    assert blocks["optimum_sightings"]["landmarks"] == blocks["optimum"]["landmarks"]
