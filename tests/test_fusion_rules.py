"""Fusion rules: MP-CSLAM, TMP-CSLAM and the reference rules on synthetic RobotMaps."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from swarm.core.fusion.rules import RULES, SHARED_FRAME_RULES, FusionParams, fuse, mp, tmp
from swarm.core.fusion.types import RobotMap, local_estimates, particle_spread

SUMMARY_RULES = sorted(set(RULES) - set(SHARED_FRAME_RULES))  # ddf fuses marginals: tests/test_ddf.py
TIGHT = FusionParams(tol=1e-10, max_iter=1000)


def make_map(rng, robot, ids, centres, sigma=0.2, n=100, first_seen=None, dtype=np.float32):
    """A RobotMap with particle clouds of spread ``sigma`` [m] around ``centres`` (L, 2)."""
    ids = np.asarray(ids)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), ids.shape)
    noise = sig[:, None, None] * rng.normal(size=(ids.size, n, 2))
    positions = np.asarray(centres)[:, None, :] + noise
    w = rng.uniform(0.2, 1.0, n)
    fs = np.zeros(ids.size, dtype=np.int64) if first_seen is None else np.asarray(first_seen)
    return RobotMap(robot, w / w.sum(), ids, positions.astype(dtype),
                    np.tile(0.01 * np.eye(2), (ids.size, 1, 1)), fs)


def scene(rng, robots=3, landmarks=12, n=(60, 100, 80, 120, 90)):
    """Robots seeing random (overlapping) subsets of landmarks, drifted estimates."""
    truth = rng.uniform(-40.0, 40.0, (landmarks, 2))
    maps = []
    for c in range(robots):
        ids = np.flatnonzero(rng.random(landmarks) < 0.75)
        centres = truth[ids] + rng.normal(0.0, 0.5, (ids.size, 2))
        maps.append(make_map(rng, f"r{c}", ids, centres, rng.uniform(0.05, 0.4, ids.size),
                             n[c], rng.integers(0, 3000, ids.size)))
    return maps


def mirrored_pair(rng, t_a=0, t_b=0):
    """Two robots whose clouds of one landmark are point reflections of each other."""
    a = make_map(rng, "a", [7], [[0.0, 0.0]], 0.3, first_seen=[t_a], dtype=np.float64)
    mirrored = 2.0 * np.array([1.0, 0.5]) - a.positions
    b = RobotMap("b", a.weights, a.ids, mirrored, a.covariances, np.array([t_b]))
    return a, b


def test_mp_identical_robots_give_their_common_estimate_and_equal_weights():
    rng = np.random.default_rng(30)
    base = make_map(rng, "r0", [1, 4, 9], rng.uniform(-5, 5, (3, 2)))
    maps = [RobotMap(name, base.weights, base.ids, base.positions, base.covariances,
                     base.first_seen) for name in ("r0", "r1", "r2")]
    fused = mp(maps)
    np.testing.assert_allclose(fused.weights, 1.0 / 3.0, atol=1e-12)
    np.testing.assert_allclose(fused.positions, local_estimates(base), atol=1e-9)


def test_mp_is_pulled_toward_the_tighter_cloud():
    rng = np.random.default_rng(31)
    tight = make_map(rng, "tight", [0], [[0.0, 0.0]], 0.05)
    loose = make_map(rng, "loose", [0], [[1.0, 0.0]], 0.5)
    fused = mp([tight, loose])
    z_tight, z_loose = local_estimates(tight)[0], local_estimates(loose)[0]
    mean = 0.5 * (z_tight + z_loose)
    toward = (fused.positions[0] - mean) @ (z_tight - z_loose) / np.sum((z_tight - z_loose) ** 2)
    assert toward > 0.2  # at least 20 % of the gap from the mean toward the tight robot
    assert fused.weights[0, fused.robots.index("tight")] > 0.7


def test_tmp_two_robot_initial_weights_match_eqs_17_to_19():
    rng = np.random.default_rng(32)
    a_param = 1.3e-3
    a, b = mirrored_pair(rng, t_a=250, t_b=1900)
    fused = tmp([a, b], FusionParams(R=0, a=a_param))
    w_a = 1.0 / (1.0 + np.exp(-a_param * (1900 - 250)))
    np.testing.assert_allclose(fused.weights[0], [w_a, 1.0 - w_a], rtol=1e-12)
    assert fused.iterations[0] == 0


def test_tmp_softmax_is_stable_for_huge_time_gaps():
    rng = np.random.default_rng(33)
    maps = [make_map(rng, f"r{c}", [0], [[0.0, 0.0]], first_seen=[t])
            for c, t in enumerate((10**9, 5, 10**6))]
    fused = tmp(maps, FusionParams(R=0, a=1.0))
    np.testing.assert_array_equal(fused.weights[0], [0.0, 1.0, 0.0])


def test_tmp_earlier_robot_weighs_more_in_the_first_median():
    rng = np.random.default_rng(34)
    a, b = mirrored_pair(rng, t_a=0, t_b=2000)
    z_a = local_estimates(a)[0]
    mp1, tmp1 = mp([a, b], FusionParams(R=1)), tmp([a, b], FusionParams(R=1))
    np.testing.assert_allclose(mp1.weights[0], [0.5, 0.5], atol=1e-6)  # symmetric
    assert tmp1.weights[0, 0] > 0.55
    assert np.linalg.norm(tmp1.positions[0] - z_a) < np.linalg.norm(mp1.positions[0] - z_a) - 0.05


@pytest.mark.parametrize("name", SUMMARY_RULES)
def test_single_robot_landmarks_keep_their_local_estimate(name):
    rng = np.random.default_rng(35)
    a = make_map(rng, "a", [1, 2, 3], rng.uniform(-9, 9, (3, 2)), n=70)
    b = make_map(rng, "b", [3, 5], rng.uniform(-9, 9, (2, 2)), n=40)
    fused = RULES[name]([a, b], FusionParams())
    np.testing.assert_array_equal(fused.ids, [1, 2, 3, 5])
    np.testing.assert_allclose(fused.positions[:2], local_estimates(a)[:2], atol=1e-12)
    np.testing.assert_allclose(fused.positions[3], local_estimates(b)[1], atol=1e-12)
    np.testing.assert_array_equal(fused.weights[[0, 1, 3]], [[1, 0], [1, 0], [0, 1]])
    np.testing.assert_array_equal(fused.iterations[[0, 1, 3]], 0)
    np.testing.assert_allclose(fused.weights.sum(1), 1.0)


def robust_scene(rng, outlier):
    """Five robots on a pentagon of radius 0.3 m around the truth, one maybe 5 m off."""
    angles = 2 * np.pi * np.arange(5) / 5 + rng.uniform(0, 2 * np.pi)
    centres = 0.3 * np.stack((np.cos(angles), np.sin(angles)), 1) + rng.normal(0, 0.03, (5, 2))
    if outlier:
        centres[2] += [3.0, 4.0]
    return [make_map(rng, f"r{c}", [0], centres[c:c + 1], 0.1) for c in range(5)]


def test_robust_drops_a_5m_outlier_among_5_robots():
    rng = np.random.default_rng(36)
    maps = robust_scene(rng, outlier=True)
    fused, mean = RULES["robust"](maps, FusionParams()), RULES["mean"](maps, FusionParams())
    honest = np.mean([local_estimates(m)[0] for i, m in enumerate(maps) if i != 2], axis=0)
    np.testing.assert_array_equal(fused.weights[0], [0.25, 0.25, 0.0, 0.25, 0.25])
    np.testing.assert_allclose(fused.positions[0], honest, atol=1e-12)
    assert np.linalg.norm(mean.positions[0]) > 0.8  # the mean is dragged ~1 m


def test_robust_without_outlier_weights_robots_by_first_observation_time():
    rng = np.random.default_rng(37)
    p = FusionParams()
    maps = robust_scene(rng, outlier=False)  # equal first-observation steps: the plain mean
    fused, mean = RULES["robust"](maps, p), RULES["mean"](maps, p)
    np.testing.assert_allclose(fused.positions, mean.positions, atol=1e-12)
    two = scene(rng, robots=2)  # nothing is cut with two robots; inverse-variance time weights
    fused = RULES["robust"](two, p)
    shared = [i for i, lid in enumerate(fused.ids) if all(lid in m.ids for m in two)]
    assert shared
    for i in shared:
        t = np.array([m.first_seen[np.searchsorted(m.ids, fused.ids[i])] for m in sorted(two, key=lambda m: m.robot)])
        w = 1.0 / (p.sigma0 + p.drift * t) ** 2
        np.testing.assert_allclose(fused.weights[i], w / w.sum(), rtol=1e-12)
        assert (fused.weights[i][0] > fused.weights[i][1]) == (t[0] < t[1]) or t[0] == t[1]


def test_best_takes_the_robot_with_the_smallest_spread():
    rng = np.random.default_rng(38)
    a = make_map(rng, "a", [0, 1], [[0, 0], [5, 5]], [0.1, 0.6])
    b = make_map(rng, "b", [0, 1], [[1, 0], [6, 5]], [0.4, 0.2])
    fused = RULES["best"]([a, b], FusionParams())
    spread_a, spread_b = particle_spread(a), particle_spread(b)
    assert spread_a[0] < spread_b[0] and spread_b[1] < spread_a[1]
    np.testing.assert_array_equal(fused.weights, [[1, 0], [0, 1]])
    np.testing.assert_allclose(fused.positions, [local_estimates(a)[0], local_estimates(b)[1]])


def test_gm_resists_one_outlier_and_reports_consistent_weights():
    rng = np.random.default_rng(39)
    maps = robust_scene(rng, outlier=True)
    fused = RULES["gm"](maps, FusionParams(tol=1e-10, max_iter=1000))
    assert np.linalg.norm(fused.positions[0]) < 0.3
    local = np.array([local_estimates(m)[0] for m in maps])
    np.testing.assert_allclose(fused.weights[0] @ local, fused.positions[0], atol=1e-6)


@pytest.mark.parametrize("name", SUMMARY_RULES)
def test_rules_are_invariant_to_robot_order(name):
    rng = np.random.default_rng(40)
    maps = scene(rng, robots=4)
    ref = RULES[name](maps, FusionParams())
    for perm in ([3, 1, 0, 2], [2, 3, 1, 0]):
        out = RULES[name]([maps[i] for i in perm], FusionParams())
        assert out.robots == ref.robots
        for field in ("ids", "positions", "weights", "iterations"):
            np.testing.assert_array_equal(getattr(out, field), getattr(ref, field))


def loop_reference(maps, initial, params):
    """Slow obvious MP/TMP: one landmark at a time, scipy for every median."""
    ids = sorted(set().union(*(set(m.ids.tolist()) for m in maps)))
    robots = sorted(maps, key=lambda m: m.robot)
    out = np.zeros((len(ids), 2))
    for li, lid in enumerate(ids):
        seen = [m for m in robots if lid in m.ids]
        z = [m.positions[list(m.ids).index(lid)].astype(float) for m in seen]
        w = [m.weights / m.weights.sum() for m in seen]
        big_w = np.array(initial(seen, lid), dtype=float)
        for _ in range(params.R if len(seen) > 1 else 0):
            pts = np.concatenate(z)
            wts = np.concatenate([big_w[c] * w[c] for c in range(len(seen))])
            f = lambda y: np.sum(wts * np.linalg.norm(pts - y, axis=1))  # noqa: E731
            o = minimize(f, wts @ pts / wts.sum(), method="Nelder-Mead",
                         options={"xatol": 1e-11, "fatol": 1e-15, "maxiter": 40000}).x
            d = np.array([w[c] @ np.linalg.norm(z[c] - o, axis=1) for c in range(len(seen))])
            big_w = (1 / d) / np.sum(1 / d)
        out[li] = sum(big_w[c] * (w[c] @ z[c]) for c in range(len(seen)))
    return np.array(ids), out



def initial_weights(rule: str, a: float):
    """The loop reference's initial robot weights: MP 1/|C| (eq. 10), TMP softmax(-a t) (eqs. 17-19)."""
    if rule == "mp":
        return lambda seen, lid: np.full(len(seen), 1.0 / len(seen))

    def tmp_initial(seen, lid):
        t = np.array([m.first_seen[list(m.ids).index(lid)] for m in seen], dtype=float)
        e = np.exp(-a * (t - t.min()))
        return e / e.sum()

    return tmp_initial


def assert_rule_matches_loop(rule: str, maps, params) -> None:
    """The batched rule equals the slow per-landmark loop reference on ``maps``."""
    ids, ref = loop_reference(maps, initial_weights(rule, params.a), params)
    fused = RULES[rule](maps, params)
    np.testing.assert_array_equal(fused.ids, ids)
    np.testing.assert_allclose(fused.positions, ref, atol=1e-6)

@pytest.mark.parametrize("rule", ["mp", "tmp"])
def test_batched_rules_equal_a_slow_per_landmark_loop(rule):
    rng = np.random.default_rng(41)
    maps = scene(rng, robots=3, landmarks=8)
    params = FusionParams(R=3, a=1e-3, tol=1e-11, max_iter=2000)
    assert_rule_matches_loop(rule, maps, params)


def test_collapsed_cloud_on_the_median_is_guarded():
    """A robot whose particles all coincide: O lands on them and D = 0."""
    rng = np.random.default_rng(42)
    a = make_map(rng, "a", [0], [[0.0, 0.0]], 0.0)
    b = make_map(rng, "b", [0], [[0.5, 0.0]], 0.3)
    fused = mp([a, b])
    assert np.all(np.isfinite(fused.weights)) and np.all(np.isfinite(fused.positions))
    assert fused.weights[0, 0] > 0.99


def test_mixed_particle_counts_and_dtypes_agree():
    rng = np.random.default_rng(43)
    maps = scene(rng, robots=3)
    as64 = [RobotMap(m.robot, m.weights, m.ids, m.positions.astype(np.float64), m.covariances,
                     m.first_seen) for m in maps]
    for name in ("mp", "tmp"):
        np.testing.assert_allclose(RULES[name](maps).positions, RULES[name](as64).positions)


def test_fuse_dispatch_and_parameter_checks():
    rng = np.random.default_rng(44)
    maps = scene(rng, robots=2)
    np.testing.assert_array_equal(fuse(maps, "mean").positions, RULES["mean"](maps).positions)
    with pytest.raises(KeyError):
        fuse(maps, "nope")
    with pytest.raises(ValueError):
        FusionParams(R=-1)
    with pytest.raises(ValueError):
        mp([maps[0], maps[0]])  # duplicate robot names


@pytest.mark.parametrize("name", SUMMARY_RULES)
def test_maps_without_landmarks_fuse_to_an_empty_map(name):
    rng = np.random.default_rng(45)
    empty = make_map(rng, "a", np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
    other = make_map(rng, "b", [3], [[1.0, 2.0]])
    also_empty = make_map(rng, "c", np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
    assert RULES[name]([empty, also_empty]).positions.shape == (0, 2)
    fused = RULES[name]([empty, other])
    np.testing.assert_array_equal(fused.ids, [3])
    np.testing.assert_allclose(fused.positions, local_estimates(other))
