"""The centralised batch optimum (swarm.core.optimum, swarm.run.optimum_*): GTSAM against an independent solver,
the noise model against the truth, and the chart the odometry covariance lives in."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import least_squares

from sim.builtins import resolve
from sim.scenario import RobotSpec, Scenario
from swarm.core.faults import Fault, FaultKind
from swarm.core.metrics import map_errors
from swarm.core.motion import BicycleModel, UnicycleModel
from swarm.core.optimum import ODOMETRY_FLOOR, RobotTrack, increments, keyframe_rows, logmap
from swarm.core.params import Params
from swarm.run.optimum import optimum_for_scenario, optimum_metrics, scenario_frames
from swarm.run.optimum_graph import SolveOptions, factor_errors
from swarm.run.optimum_solve import batch_map

gtsam = pytest.importorskip("gtsam")

SEED = 11


def small_scenario() -> Scenario:
    """Two robots, 180 steps (13.5 m each, one turn each), 9 landmarks, some seen by both."""
    lm = np.array([[4.0, 5.0], [9.0, -4.0], [13.0, 6.0], [14.0, 12.0], [10.0, 18.0],
                   [6.0, 24.0], [-3.0, 16.0], [-4.0, 6.0], [6.0, 10.0]])
    robots = (RobotSpec("a", np.array([0.0, 0.0, 0.0]), np.array([[8.0, 0.0], [8.0, 20.0]])),
              RobotSpec("b", np.array([12.0, 20.0, np.pi]), np.array([[4.0, 20.0], [4.0, 0.0]])))
    return Scenario("tiny", lm, robots, 180, Params(max_range=15.0))


def wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def se2_compose(a, b):
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     wrap(a[..., 2] + b[..., 2])], axis=-1)


def se2_between(a, b):
    """a^-1 b (..., 3); b's third column may be anything for a point (it is then ignored)."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], axis=-1)


def se2_log(p):
    """Logmap (..., 3) by inverting V(w) = [[sin w, -(1 - cos w)], [1 - cos w, sin w]] / w
    (independent of the library's half-angle closed form)."""
    w = wrap(p[..., 2])
    tiny = np.abs(w) < 1e-9
    ws = np.where(tiny, 1.0, w)
    a = np.where(tiny, 1.0, np.sin(ws) / ws)
    b = np.where(tiny, 0.0, (1 - np.cos(ws)) / ws)
    det = a * a + b * b  # V^-1 = [[a, b], [-b, a]] / det
    return np.stack([(a * p[..., 0] + b * p[..., 1]) / det, (-b * p[..., 0] + a * p[..., 1]) / det, w], axis=-1)


def interval_odometry(frames, motion, Q):
    """Composed control and its covariance by recomposing every perturbed control (O(n^2))."""
    def rel(us):
        x = np.zeros((1, 3))
        for f, u in zip(frames, us):
            x = motion.move(x, u, f.dt)
        return x[0]

    u0 = [f.control.astype(float) for f in frames]
    r0, h = rel(u0), 1e-6
    J = np.zeros((3, 2 * len(frames)))
    for i in range(len(frames)):
        for j in range(2):
            up, um = [u.copy() for u in u0], [u.copy() for u in u0]
            up[i][j] += h
            um[i][j] -= h
            J[:, 2 * i + j] = (se2_log(se2_between(r0, rel(up))) - se2_log(se2_between(r0, rel(um)))) / (2 * h)
    cov = J @ np.kron(np.eye(len(frames)), Q) @ J.T + np.diag(np.square(ODOMETRY_FLOOR))
    return r0, cov


def graph_inputs(tr, params, motion, slot):
    """(odometry (K, 3), whitening (K, 3, 3), keyframe (M,), landmark slot (M,), z (M, 2)) of a track."""
    rows = keyframe_rows(tr.frames)
    odo = [interval_odometry(tr.frames[a:b], motion, params.Q) for a, b in zip(rows[:-1], rows[1:])]
    whiten = np.array([np.linalg.cholesky(np.linalg.inv(c)).T for _, c in odo])  # W^T W = Sigma^-1
    kf = np.concatenate([np.full(len(tr.frames[r - 1].ids), k) for k, r in enumerate(rows) if k > 0])
    ids = np.concatenate([tr.frames[r - 1].ids for r in rows[1:]])
    z = np.concatenate([tr.frames[r - 1].z for r in rows[1:]])
    return np.array([d for d, _ in odo]), whiten, kf.astype(int), np.array([slot[int(j)] for j in ids]), z


def scipy_solution(tracks, params, motion, ids, x0_poses, x0_landmarks, start_sigma):
    """Landmarks (L, 2) minimising the same whitened residuals with scipy's least_squares."""
    slot = {int(j): i for i, j in enumerate(ids)}
    inputs = [graph_inputs(tr, params, motion, slot) for tr in tracks]
    sizes = [3 * len(p) for p in x0_poses]

    def residuals(x):
        out, at = [], 0
        lms = np.column_stack([x[sum(sizes):].reshape(-1, 2), np.zeros(len(ids))])
        for tr, (delta, W, kf, js, z), n in zip(tracks, inputs, sizes):
            P = x[at:at + n].reshape(-1, 3)
            at += n
            out.append(se2_log(se2_between(tr.start, P[0])) / np.asarray(start_sigma))
            e = se2_log(se2_between(delta, se2_between(P[:-1], P[1:])))
            out.append(np.einsum("kij,kj->ki", W, e))
            g = se2_between(P[kf], lms[js])
            out.append((wrap(np.arctan2(g[:, 1], g[:, 0]) - z[:, 1])) / params.sigma_b)
            out.append((np.hypot(g[:, 0], g[:, 1]) - z[:, 0]) / params.sigma_r)
        return np.concatenate([np.ravel(o) for o in out])

    x0 = np.concatenate([np.ravel(p) for p in x0_poses] + [np.ravel(x0_landmarks)])
    sol = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return sol.x[sum(sizes):].reshape(-1, 2)


def test_gtsam_equals_independent_least_squares():
    sc = small_scenario()
    frames, true = scenario_frames(sc, SEED)
    tracks = [RobotTrack(r.id, r.start, frames[r.id]) for r in sc.robots]
    motion = BicycleModel(sc.params.wheelbase)
    options = SolveOptions(relative_tol=1e-14, absolute_tol=1e-14)
    res = batch_map(tracks, sc.params, motion, options)
    seen = [set(np.concatenate([f.ids for f in frames[r]]).tolist()) for r in ("a", "b")]
    assert seen[0] & seen[1], "the scenario must couple the two robots"
    truth_poses = [true[tr.robot][keyframe_rows(tr.frames)] for tr in tracks]
    xy = scipy_solution(tracks, sc.params, motion, res.ids, truth_poses, sc.landmarks[res.ids],
                        options.start_sigma)
    assert len(res.ids) >= 6
    assert np.max(np.abs(res.xy - xy)) < 1e-6
    assert np.max(np.abs(res.xy - sc.landmarks[res.ids])) > 1e-3  # a real estimate, not the truth


def test_factor_errors_at_the_truth_match_their_degrees_of_freedom():
    """At the true values E[0.5 chi2_3] = 1.5 per odometry factor, E[0.5 chi2_2] = 1 per observation.

    paper-square, first 2000 steps (one corner for each robot): 1000 odometry factors
    (0.5 chi2_3 has sd 1.22, so the mean's sd is 0.039) and ~4400 observations (sd 0.015).
    Tolerances 0.15 and 0.06 are ~4 sd.
    """
    sc = dataclasses.replace(resolve("paper-square"), steps=2000)
    frames, true = scenario_frames(sc, SEED)
    p = sc.params
    tracks = [RobotTrack(r.id, r.start, frames[r.id]) for r in sc.robots]
    poses = [true[tr.robot][keyframe_rows(tr.frames)] for tr in tracks]
    fe = factor_errors(tracks, BicycleModel(p.wheelbase), p.Q, p.sigma_r, p.sigma_b, poses, sc.landmarks)
    assert len(fe.odometry) == 1000 and len(fe.range_bearing) > 3000
    assert abs(fe.odometry.mean() - 1.5) < 0.15
    assert abs(fe.range_bearing.mean() - 1.0) < 0.06
    assert np.all(fe.prior < 1e-12)


def test_logmap_is_the_chart_of_gtsam_between_factors():
    rng = np.random.default_rng(SEED)
    poses = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    poses[:5, 2] = [0.0, 1e-6, -1e-5, 3e-4, np.pi - 1e-9]
    ours = logmap(poses)
    for p, v in zip(poses, ours):
        g = gtsam.Pose2(*p)
        assert np.allclose(gtsam.Pose2.Logmap(g), v, atol=1e-10)
        assert np.allclose(gtsam.Pose2().localCoordinates(g), v, atol=1e-10)


@pytest.mark.parametrize("motion", [BicycleModel(4.0), UnicycleModel()])
def test_increments_are_the_motion_model_from_the_origin(motion):
    sc = small_scenario()
    frames, _ = scenario_frames(sc, SEED)
    fs = frames["a"][:40]
    d = increments(fs, motion)
    rng = np.random.default_rng(SEED)
    pose = np.array([[1.0, -2.0, 0.7]])
    for f, di in zip(fs, d):
        moved = motion.move(pose, f.control, f.dt)[0]
        assert np.allclose(motion.move(np.zeros((1, 3)), f.control, f.dt)[0], di, atol=1e-14)
        assert np.allclose(se2_compose(pose[0], di), moved, atol=1e-12)  # left invariance
        pose = np.array([[*rng.uniform(-3, 3, 2), rng.uniform(-3, 3)]])


def test_faulty_robots_are_left_out_and_the_metrics_blocks_are_map_errors():
    sc = dataclasses.replace(small_scenario(), faults=(Fault("b", FaultKind.OFFSET, dx=5.0),))
    maps = optimum_for_scenario(sc, SEED)
    assert set(maps["optimum_solo"]) == {"a"} and set(maps["optimum"].poses) == {"a"}
    blocks = optimum_metrics(maps, sc.landmarks)
    direct = map_errors(maps["optimum"].ids, maps["optimum"].xy, sc.landmarks)
    for key in ("landmark_rmse_m", "x_err_m", "y_err_m", "mean_err_m"):
        assert blocks["optimum"][key] == direct[key] == blocks["optimum_solo"][key]
    assert blocks["optimum"]["landmarks"] == direct["n"] > 0
    both = optimum_metrics(optimum_for_scenario(small_scenario(), SEED), sc.landmarks)
    solo = [b["landmark_rmse_m"] for b in both["optimum_solo"]["robots"].values()]
    assert len(solo) == 2 and both["optimum_solo"]["landmark_rmse_m"] == pytest.approx(np.mean(solo))


def test_a_robot_alone_is_solved_where_cholesky_called_it_indeterminate():
    """paper-square seed 11: r1's solo graph made iSAM2's Cholesky raise "indeterminate" at a
    landmark it observed 92 times; the QR factorisation solves it, and the joint map beats it."""
    sc = resolve("paper-square")
    block = optimum_metrics(optimum_for_scenario(sc, 11), np.asarray(sc.landmarks))
    assert set(block["optimum_solo"]["robots"]) == {"r1", "r2"}
    assert block["optimum"]["landmark_rmse_m"] < block["optimum_solo"]["landmark_rmse_m"] < 2.0
