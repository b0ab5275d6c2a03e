"""Duplicate merging in the fusion stack: same answers as the un-merged computation."""
from __future__ import annotations

import numpy as np
import pytest

from swarm.core.fusion import stack as stack_module
from reweight_oracle import median_distances  # the oracle's eq. 9 (the library's is compiled)
from swarm.core.fusion.rules import RULES, FusionParams, mp_initial_weights, mposterior_weights
from swarm.core.fusion.stack import Merge, stack_maps
from swarm.core.fusion.types import RobotMap, local_estimates
from test_fusion_rules import assert_rule_matches_loop

TIGHT = FusionParams(tol=1e-10, max_iter=1000)


def resampled_map(rng, robot, ids, centres, n, distinct, shuffle=False, dtype=np.float32):
    """A RobotMap whose landmark l has only distinct[l] different particle positions.

    Like FastSLAM after resampling: stratified draws of ancestor indices (sorted, so
    copies are neighbours, as ``FastSLAM2.summary`` publishes them), or shuffled
    (copies anywhere) if ``shuffle``.
    """
    ids = np.asarray(ids)
    positions = np.empty((ids.size, n, 2))
    for l, (centre, k) in enumerate(zip(centres, distinct)):
        cloud = centre + rng.uniform(0.02, 0.4) * rng.normal(size=(k, 2))
        ancestors = np.sort(rng.integers(0, k, n))
        ancestors[:k] = np.arange(k)  # every distinct point appears
        ancestors = rng.permutation(ancestors) if shuffle else np.sort(ancestors)
        positions[l] = cloud[ancestors]
    w = rng.uniform(0.2, 1.0, n)
    return RobotMap(robot, w / w.sum(), ids, positions.astype(dtype),
                    np.tile(0.01 * np.eye(2), (ids.size, 1, 1)),
                    rng.integers(0, 3000, ids.size))


def duplicate_scene(rng, robots=4, landmarks=10, shuffle=False, fewest=1):
    """Robots with different N and landmark subsets; most landmarks have 1-5 distinct
    positions, a few ~N (those in view). The last landmark is seen by the first robots
    only and is the largest (trailing robots without points in the widest row).
    fewest : the least number of distinct positions (1 = collapsed clouds)."""
    truth = rng.uniform(-30.0, 30.0, (landmarks, 2))
    n = (100, 60, 100, 80, 100)
    maps = []
    for c in range(robots):
        ids = np.flatnonzero(rng.random(landmarks) < 0.8)
        ids = ids[ids < landmarks - 1]
        if c < 2:
            ids = np.append(ids, landmarks - 1)
        distinct = np.where(rng.random(ids.size) < 0.25, n[c], rng.integers(fewest, 6, ids.size))
        distinct[ids == landmarks - 1] = n[c]
        centres = truth[ids] + rng.normal(0.0, 0.5, (ids.size, 2))
        maps.append(resampled_map(rng, f"r{c}", ids, centres, n[c], distinct, shuffle,
                                  np.float64 if c == 3 else np.float32))
    return maps


@pytest.fixture
def unmerged(monkeypatch):
    """Run the rules with merging disabled."""
    def run(rule, maps, params):
        with monkeypatch.context() as m:
            m.setattr(stack_module, "MERGE_DUPLICATES", Merge.NONE)
            return rule(maps, params)
    return run


@pytest.mark.parametrize("shuffle", [False, True], ids=["neighbours", "shuffled"])
@pytest.mark.parametrize("merge", [Merge.RUNS, Merge.ALL])
def test_merged_stack_keeps_the_distinct_points_and_their_weights(merge, shuffle):
    rng = np.random.default_rng(60)
    maps = duplicate_scene(rng, shuffle=shuffle)
    merged, full = stack_maps(maps, merge=merge), stack_maps(maps, merge=Merge.NONE)
    ordered = sorted(maps, key=lambda m: m.robot)
    for c, m in enumerate(ordered):
        w = m.weights / m.weights.sum()
        for l, lid in enumerate(m.ids):
            row = np.searchsorted(merged.ids, lid)
            mine = merged.owner[row] == c
            mine &= merged.particle_w[row] > 0
            pts, wts = merged.points[row][mine], merged.particle_w[row][mine]
            exact = np.unique(m.positions[l].astype(float), axis=0)
            if merge is Merge.ALL or not shuffle:  # every copy found
                assert merged.counts[row, c] == len(exact) == len(pts)
            else:
                assert len(exact) <= merged.counts[row, c] <= m.n_particles
            # each point carries the summed weight of the particles sitting on it
            for p, wp in zip(pts, wts):
                on = np.all(m.positions[l].astype(float) == p, axis=1)
                share = w[on].sum() if merge == "all" or not shuffle else None
                if share is not None:
                    assert wp == pytest.approx(share, rel=1e-12, abs=1e-15)
            assert wts.sum() == pytest.approx(1.0, rel=1e-12)
            np.testing.assert_allclose(wts @ pts, local_estimates(m)[l], atol=1e-12)
            assert full.counts[row, c] == m.n_particles
    assert merged.points.shape[1] < full.points.shape[1]
    np.testing.assert_array_equal(merged.sizes, merged.counts.sum(axis=1))


def test_fastslam_like_maps_compact_to_the_distinct_counts():
    rng = np.random.default_rng(61)
    m = resampled_map(rng, "a", [0, 1, 2], np.zeros((3, 2)), 100, [1, 3, 100])
    s = stack_maps([m])
    np.testing.assert_array_equal(s.counts[:, 0], [1, 3, 100])
    assert s.points.shape == (3, 100, 2)
    np.testing.assert_allclose(s.particle_w.sum(axis=1), 1.0)


@pytest.mark.parametrize("shuffle", [False, True], ids=["neighbours", "shuffled"])
@pytest.mark.parametrize("name", sorted(RULES))
def test_every_rule_equals_its_unmerged_computation(name, shuffle, unmerged):
    rng = np.random.default_rng(62)
    maps = duplicate_scene(rng, shuffle=shuffle)
    for params, atol in ((TIGHT, 1e-8), (FusionParams(), 1e-6)):
        ref = unmerged(RULES[name], maps, params)
        out = RULES[name](maps, params)
        np.testing.assert_array_equal(out.ids, ref.ids)
        np.testing.assert_allclose(out.positions, ref.positions, atol=atol)
        np.testing.assert_allclose(out.weights, ref.weights, atol=atol * 10)


@pytest.mark.parametrize("merge", [Merge.RUNS, Merge.ALL])
def test_merge_modes_agree(merge):
    rng = np.random.default_rng(63)
    maps = duplicate_scene(rng, shuffle=True)
    for name in ("mp", "tmp"):
        a = RULES[name](maps, TIGHT)
        with pytest.MonkeyPatch.context() as m:
            m.setattr(stack_module, "MERGE_DUPLICATES", merge)
            b = RULES[name](maps, TIGHT)
        np.testing.assert_allclose(a.positions, b.positions, atol=1e-8)


@pytest.mark.parametrize("rule", ["mp", "tmp"])
def test_merged_rules_equal_the_slow_loop_on_duplicate_heavy_maps(rule):
    rng = np.random.default_rng(64)
    maps = duplicate_scene(rng, robots=3, landmarks=6, fewest=2)  # the loop has no D floor
    params = FusionParams(R=3, a=1e-3, tol=1e-11, max_iter=2000)
    assert_rule_matches_loop(rule, maps, params)


def test_mposterior_weights_merged_equal_unmerged_per_landmark():
    rng = np.random.default_rng(65)
    maps = duplicate_scene(rng, robots=5, landmarks=14)
    merged, full = stack_maps(maps), stack_maps(maps, merge=Merge.NONE)
    w_m, it_m = mposterior_weights(merged, mp_initial_weights(merged.seen), TIGHT)
    w_f, it_f = mposterior_weights(full, mp_initial_weights(full.seen), TIGHT)
    np.testing.assert_allclose(w_m, w_f, atol=1e-7)
    assert np.all(it_m[~merged.shared] == 0)


def test_median_distances_match_a_loop():
    rng = np.random.default_rng(66)
    s = stack_maps(duplicate_scene(rng))
    rows = np.flatnonzero(s.shared)
    px, py = s.points[rows, :, 0], s.points[rows, :, 1]
    n_p = px.shape[1]
    counts = s.counts[rows]
    segments = np.arange(rows.size)[:, None] * n_p + np.cumsum(counts, axis=1) - counts
    median = rng.normal(size=(rows.size, 2))
    got = median_distances(px, py, s.particle_w[rows], segments, s.seen[rows], median)
    for i, l in enumerate(rows):
        for c in range(len(s.robots)):
            mine = s.owner[l] == c
            mine &= s.particle_w[l] > 0
            d = np.hypot(px[i] - median[i, 0], py[i] - median[i, 1])
            want = s.particle_w[l][mine] @ d[mine] if s.seen[l, c] else 0.0
            assert got[i, c] == pytest.approx(want, rel=1e-12, abs=1e-15)
