"""Feedback by smoothing (swarm.core.smoothing): the drift model against Monte Carlo dead
reckoning, the smoother on a map with a known drift, and the robot core's checkpoint."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim.builtins import load
from sim.world import World
from swarm.core.feedback import Feedback
from swarm.core.fusion.rules import RULES
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap, local_estimates
from swarm.core.frames import Frame
from swarm.core.motion import BicycleModel, UnicycleModel
from swarm.core.params import Params
from swarm.core.robot import FuseDue, RobotCore
from swarm.core.smoothing import corrected_poses
from swarm.core.drift import DriftTrack, control_jacobians
from swarm.core.smoothing import J, smooth_shift
from swarm.run.setup import scenario_core
from swarm.run.simulate import simulate


def _dead_reckon(pose: np.ndarray, u: np.ndarray, dt: float, wb: float) -> np.ndarray:
    """Bicycle eq. 1 for R runs at once, each with its own control: pose (R, 3), u (R, 2)."""
    v, g = u[:, 0], u[:, 1]
    h = pose[:, 2] + g
    return np.column_stack([pose[:, 0] + v * dt * np.cos(h), pose[:, 1] + v * dt * np.sin(h),
                            pose[:, 2] + v * dt * np.sin(g) / wb])


def test_the_drift_covariance_matches_monte_carlo_dead_reckoning():
    """C(T) is the covariance of the rigid correction g = (t, phi), x_true = x_est + t + phi J x_est,
    of a path driven with noisy controls: 4000 runs of 400 steps, far from the origin (the lever
    arm B(p) matters) and turning."""
    p, wb, runs, steps = Params(), 4.0, 4000, 400
    rng = np.random.default_rng(11)
    u_true = np.array([3.0, np.radians(8.0)])
    true = np.tile([60.0, -25.0, 0.4], (runs, 1))
    est = true.copy()
    track = DriftTrack(steps, np.zeros((3, 3)), est[0], BicycleModel(wb), p.Q)
    for k in range(steps):
        u = u_true + rng.normal(0, [p.sigma_v, p.sigma_g], size=(runs, 2))  # what the robot measured
        true, est = _dead_reckon(true, np.tile(u_true, (runs, 1)), p.dt, wb), _dead_reckon(est, u, p.dt, wb)
        track.advance(Frame("r1", k + 1, (k + 1) * p.dt, p.dt, u[0]), est[0])
    track.flush()
    phi = true[:, 2] - est[:, 2]
    t = true[:, :2] - est[:, :2] - phi[:, None] * est[:, :2] @ J.T  # t = x_true - x_est - phi J x_est
    empirical = np.cov(np.column_stack([t, phi]).T)
    model_c = track.C[track.n]
    assert np.all(np.abs(np.diag(empirical) / np.diag(model_c) - 1) < 0.12), (np.diag(empirical), np.diag(model_c))
    corr = lambda c: c[0, 2] / np.sqrt(c[0, 0] * c[2, 2])  # noqa: E731
    assert abs(corr(empirical) - corr(model_c)) < 0.1  # the lever arm couples x and phi
    assert abs(corr(model_c)) > 0.5


@pytest.mark.parametrize("motion", [BicycleModel(4.0), UnicycleModel()])
def test_control_jacobians_are_the_motion_models(motion):
    rng = np.random.default_rng(2)
    poses = rng.uniform([-50, -50, -np.pi], [50, 50, np.pi], size=(30, 3))
    frames = [Frame("r1", k, 0.0, float(dt), np.array(u)) for k, (u, dt) in
              enumerate(zip(rng.uniform([0.5, -0.5], [3.0, 0.5], size=(30, 2)), rng.uniform(0.01, 0.1, 30)))]
    got = control_jacobians(frames, motion, poses[:, 2])
    want = np.array([motion.linearise(p[None], f.control, f.dt)[1][0] for p, f in zip(poses, frames)])
    np.testing.assert_allclose(got, want, atol=1e-8)


def _track(steps: int, q: tuple[float, float, float]) -> DriftTrack:
    tr = DriftTrack(steps, np.zeros((3, 3)), np.zeros(3), UnicycleModel(), np.eye(2))
    for k in range(steps):
        tr.n, tr.steps[k + 1], tr.C[k + 1] = k + 1, k + 1, tr.C[k] + np.diag(q)
    return tr


def _map(robot: str, xy: np.ndarray, first_seen: np.ndarray, ids: np.ndarray, sd: float = 0.01) -> RobotMap:
    n = 10
    pos = np.repeat(xy[:, None, :], n, axis=1)
    return RobotMap(robot, np.full(n, 1 / n), ids, pos, np.tile(np.eye(2) * sd ** 2, (len(ids), 1, 1)), first_seen)


def _drifted():
    """Our map of 8 landmarks, mapped in pairs at steps 0, 300, 600, 900 with the linear drift
    g(t) = t / 1000 * (0.5, -0.3, 0.01); a peer knows the first and last pair exactly."""
    rng = np.random.default_rng(5)
    truth = rng.uniform(-20, 20, size=(8, 2))
    first = np.repeat([0, 300, 600, 900], 2)
    g = first[:, None] / 1000 * np.array([0.5, -0.3, 0.01])
    mine = truth + g[:, :2] + g[:, 2:] * truth @ J.T  # x_est: the truth moved by g (to first order)
    ids = np.arange(8)
    known = np.array([0, 1, 6, 7])
    own = _map("r1", mine, first, ids)
    peer = _map("r2", truth[known], np.zeros(4, np.int64), ids[known])
    return truth, g, own, peer


def test_the_smoother_corrects_landmarks_no_peer_has_seen():
    truth, g_true, own, peer = _drifted()
    fused = RULES["mp"]([own, peer], FusionParams())
    track = _track(1000, (1e-3, 1e-3, 1e-5))
    ids, shift, g_now = smooth_shift(own, {"r1": own, "r2": peer}, fused, FusionParams(), track)
    assert list(ids) == list(range(8))
    before = np.linalg.norm(local_estimates(own) - truth, axis=1)
    after = np.linalg.norm(local_estimates(own) + shift - truth, axis=1)
    middle = np.array([2, 3, 4, 5])  # mapped at 300 and 600: no peer has them
    assert np.all(after[middle] < 0.35 * before[middle]), (before, after)
    assert np.all(after[[6, 7]] < 0.25 * before[[6, 7]])
    assert np.allclose(g_now, -g_true[-1], atol=0.2 * np.abs(g_true[-1]).max())  # the current pose: g(900)


def test_nothing_moves_without_a_peer_estimate():
    _, _, own, peer = _drifted()
    fused = RULES["mp"]([own, peer], FusionParams())
    cut = FusedMap(fused.ids, fused.positions, fused.robots, fused.weights * (np.array(fused.robots) == "r1"),
                   fused.iterations)  # the rule left the peer out (trust, the gate): weight 0
    for f, maps in ((cut, {"r1": own, "r2": peer}), (RULES["mp"]([own], FusionParams()), {"r1": own})):
        ids, shift, g_now = smooth_shift(own, maps, f, FusionParams(), _track(1000, (1e-3, 1e-3, 1e-5)))
        assert len(ids) == 0 and shift.shape == (0, 2) and np.array_equal(g_now, np.zeros(3))


def test_corrected_poses_is_the_rigid_first_order_move():
    pose = np.array([[10.0, 5.0, 3.1], [-2.0, 1.0, 0.0]])
    out = corrected_poses(pose, np.array([0.5, -0.2, 0.1]))
    assert np.allclose(out[:, :2], pose[:, :2] + [0.5, -0.2] + 0.1 * np.column_stack([-pose[:, 1], pose[:, 0]]))
    assert np.allclose(out[:, 2], [3.2 - 2 * np.pi, 0.1])  # wrapped


def test_a_smoothing_core_goes_on_bit_for_bit_from_its_checkpoint():
    sc = load("paper-square", 2700)
    world = World(sc, 4)
    frames = [world.advance() for _ in range(2700)]
    make = lambda: {r.id: RobotCore(scenario_core(sc, i, 4, ("mp", "robust"), feedback=Feedback.SMOOTH),  # noqa: E731
                                    lambda: sc.landmarks, lambda: 0.0) for i, r in enumerate(sc.robots)}
    cores, shifts = make(), []
    for k, f in enumerate(frames):
        if k == 2600:
            copy = make()["r1"]
            copy.load_state_dict(cores["r1"].state_dict())
        for rid, core in cores.items():
            for o in core.on_frame(f[rid]):
                if isinstance(o, FuseDue):
                    other = "r2" if rid == "r1" else "r1"
                    core.on_peer_alive(other, True)
                    core.on_peer_map(other, o.step, cores[other].filter.summary(other))
                    core.fuse(o)
                    shifts.append(core.feedback_shift_m)
                if k >= 2600 and rid == "r1" and isinstance(o, FuseDue):
                    copy.on_peer_alive("r2", True)
                    copy.on_peer_map("r2", o.step, cores["r2"].filter.summary("r2"))
        if k >= 2600:
            for o in copy.on_frame(f["r1"]):
                if isinstance(o, FuseDue):
                    copy.fuse(o)
    assert max(shifts) > 0.1  # the robots met (2512) and the smoother moved their maps
    assert cores["r1"].drift.n == copy.drift.n == 2700
    assert np.array_equal(cores["r1"].drift.C, copy.drift.C) and np.array_equal(cores["r1"].drift.hist, copy.drift.hist)
    assert np.array_equal(cores["r1"].filter.state.lm_mean, copy.filter.state.lm_mean)


def test_the_same_peer_estimates_a_second_time_move_nothing():
    """A round does not count again what an earlier one used: after our map has moved by the
    first shift, the same peer map and fused map move it (almost) nowhere."""
    truth, _, own, peer = _drifted()
    track, p = _track(1000, (1e-3, 1e-3, 1e-5)), FusionParams()
    ids, shift, g_now = smooth_shift(own, {"r1": own, "r2": peer}, RULES["mp"]([own, peer], p), p, track)
    moved = RobotMap("r1", own.weights, own.ids, own.positions + shift[:, None, :], own.covariances, own.first_seen)
    again, shift2, pose2 = smooth_shift(moved, {"r1": moved, "r2": peer}, RULES["mp"]([moved, peer], p), p, track)
    assert list(again) == list(ids)
    assert np.abs(shift2).max() < 0.02 * np.abs(shift).max() and np.abs(pose2).max() < 0.02 * np.abs(g_now).max()


def test_the_run_warns_where_smooth_measured_worse():
    from swarm.report.summary import build_metrics, feedback_warnings
    from swarm.run.dataset import simulate_dataset

    assert feedback_warnings("ci", True) == [] and feedback_warnings("smooth", False) == []
    slice_dir = Path(__file__).parent / "data" / "mrclam_slice"
    m = build_metrics(simulate_dataset(slice_dir, ["mp"], t_end=20.0, feedback=Feedback.SMOOTH), 0.0)
    assert [w for w in m["warnings"] if "MRCLAM" in w]
    plain = build_metrics(simulate(load("paper-square", 120), 1, ["mp"], feedback=Feedback.SMOOTH), 0.0)
    assert not [w for w in plain["warnings"] if "--feedback" in w]


def _observing_track(seen: dict[int, list[int]], frames: int = 700) -> DriftTrack:
    """A track of ``frames`` frames; landmark i observed at 10 m on the frames seen[i]."""
    tr = DriftTrack(frames, np.zeros((3, 3)), np.zeros(3), UnicycleModel(), np.eye(2) * 1e-4)
    for k in range(1, frames + 1):
        ids = np.array([i for i, rows in seen.items() if k in rows], np.int64)
        z = np.tile([10.0, 0.1], (len(ids), 1))
        tr.advance(Frame("r1", k, k * 0.025, 0.025, np.array([1.0, 0.1]), len(ids) > 0, z, ids), np.zeros(3))
    return tr


def test_survival_counts_the_first_pass_only():
    """Observed on frames 1-80, then again 600-640 (after a gap of more than GAP_FRAMES): the
    share of the first pass's weight in bins >= s (bins of BIN_FRAMES = 40 frames)."""
    tr = _observing_track({0: list(range(1, 81)) + list(range(600, 641))})
    S = tr.survival(np.array([0, 5]), np.array([1, 300]))
    assert np.allclose(S[0, :4], [1.0, 41 / 80, 1 / 80, 0.0]) and np.all(S[0, 3:] == 0)
    assert np.all(S[1, :8] == 1.0) and np.all(S[1, 8:] == 0.0)  # never observed: all at its first step (300)


def test_the_kernel_is_the_covariance_of_averaged_pose_errors():
    """sum_s S_l(s) S_m(s) dC_s, with S from DriftTrack.survival, equals the covariance of the
    landmarks' averaged errors sum_b w_lb g(b), g(b) = sum_{s <= b} dg_s, summed term by term
    from their observation weights w (off by one bin, it would not)."""
    tr = _observing_track({0: list(range(30, 200, 3)), 1: list(range(120, 260, 2))}, frames=400)
    dC = tr.bin_increments()
    nb = len(dC)
    S = tr.survival(np.array([0, 1]), np.array([30, 120]))
    w = tr.hist[:2, :nb] / tr.hist[:2, :nb].sum(axis=1, keepdims=True)
    kernel = np.einsum("s,s,sxy->xy", S[0], S[1], dC)
    direct = sum(w[0, b] * w[1, c] * dC[: min(b, c) + 1].sum(axis=0) for b in range(nb) for c in range(nb))
    np.testing.assert_allclose(kernel, direct, rtol=1e-10, atol=1e-15)
    assert nb == 11 and np.abs(kernel).max() > 0 and 0 < S[0, 3] < 1 and S[1, 2] == 1.0
