"""The compiled stack and reweighting kernels against their numpy oracles, bitwise.

``swarm.core.fusion.kernel_stack`` (duplicate merging) against tests/stack_oracle.py and
``swarm.core.fusion.kernel_reweight`` (the MP/TMP loop, eqs. 8-14) against tests/reweight_oracle.py:
the same numbers, not merely close, on seeded maps with the edge cases of a fusion round.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import reweight_oracle
import stack_oracle

from swarm.core.fusion.kernel_reweight import pairwise_sum
from swarm.core.fusion.rules import RULES, FusionParams
from swarm.core.fusion.stack import Merge, stack_maps
from swarm.core.fusion.types import RobotMap


def robot(rng, name, ids, n, collapsed=(), resampled=True, spread=0.3, dtype=np.float32):
    """A RobotMap of landmarks ``ids`` with n particles: FastSLAM-like runs of copies
    (sorted ancestors) unless not ``resampled``; the landmarks ``collapsed`` (indices into
    ids) a single point repeated n times."""
    ids = np.asarray(ids, dtype=np.int64)
    truth = ids[:, None] * np.array([1.7, -0.9]) + rng.normal(0.0, 0.5, (ids.size, 2))
    pos = truth[:, None] + spread * rng.normal(size=(ids.size, n, 2))
    if resampled:
        pos = np.take_along_axis(pos, np.sort(rng.integers(0, n, (ids.size, n)))[..., None], axis=1)
    pos[list(collapsed)] = pos[list(collapsed), :1]
    w = rng.random(n) + 0.1
    return RobotMap(name, w / w.sum(), ids, pos.astype(dtype), np.tile(np.eye(2), (ids.size, 1, 1)),
                    rng.integers(0, 3000, ids.size))


def cases():
    """name -> maps: every edge case of the layout (seeded)."""
    rng = np.random.default_rng(16)
    return {
        "random": [robot(rng, f"r{c}", range(12), 40, resampled=False) for c in range(3)],
        "runs": [robot(rng, f"r{c}", range(20), 100) for c in range(5)],
        "seen_by_one": [robot(rng, "a", [0, 1, 2, 5], 30), robot(rng, "b", [2, 3, 5, 9], 30),
                        robot(rng, "c", [7], 30)],
        "no_shared": [robot(rng, "a", [0, 1], 20), robot(rng, "b", [2, 3, 4], 20)],
        "collapsed": [robot(rng, "a", range(6), 50, collapsed=(0, 1, 2)),
                      robot(rng, "b", range(6), 50, collapsed=(0, 3)),
                      robot(rng, "c", range(6), 50, collapsed=(0,), resampled=False)],
        "uneven_n": [robot(rng, "a", range(8), 100), robot(rng, "b", range(3, 10), 7),
                     robot(rng, "c", range(10), 1), robot(rng, "d", range(0, 10, 2), 33, resampled=False)],
        "large": [robot(rng, f"r{c}", range(4), 300, resampled=c % 2 == 0, dtype=np.float64)
                  for c in range(9)],
        "unsorted_input": [robot(rng, name, range(5), 25) for name in ("zeta", "alpha", "mu")],
    }


CASES = cases()


@pytest.mark.parametrize("merge", list(Merge))
@pytest.mark.parametrize("name", sorted(CASES))
def test_stack_is_the_oracles(name, merge):
    """Every field of the stack, bitwise, under every merging."""
    got = stack_maps(CASES[name], merge=merge)
    want = stack_oracle.stack_maps(CASES[name], merge=merge)
    for field in ("ids", "seen", "local", "first_seen", "spread", "points", "particle_w", "owner",
                  "counts"):
        a, b = getattr(got, field), getattr(want, field)
        assert a.dtype == b.dtype and a.shape == b.shape, field
        assert np.array_equal(a, b), field
    assert got.robots == want.robots


PARAMS = {"default": FusionParams(), "cold_starts": FusionParams(warm_start=False),
          "weiszfeld": FusionParams(newton=False, R=3), "one": FusionParams(R=1),
          "none": FusionParams(R=0), "many": FusionParams(R=12, tol=1e-7)}


@pytest.mark.parametrize("params", sorted(PARAMS))
@pytest.mark.parametrize("rule", ["mp", "tmp"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_rules_are_the_oracles(name, rule, params):
    """Fused positions, robot weights and Weiszfeld iterations, bitwise."""
    got = RULES[rule](CASES[name], PARAMS[params])
    want = reweight_oracle.RULES[rule](CASES[name], PARAMS[params])
    assert np.array_equal(got.positions, want.positions)
    assert np.array_equal(got.weights, want.weights)
    assert np.array_equal(got.iterations, want.iterations)


def test_the_cases_reach_the_branches():
    """The cases exercise what the kernels must get right: merged runs, segments longer than
    128 points, more than 8 robots, fixed points that stop a landmark early, and rows shorter
    than the padded width."""
    runs = stack_maps(CASES["runs"])
    assert runs.counts.max() < 100 and runs.counts[runs.seen].min() >= 1
    large = stack_maps(CASES["large"])
    assert large.counts.max() == 300 and len(large.robots) == 9
    iterations = reweight_oracle.RULES["mp"](CASES["collapsed"], FusionParams()).iterations
    assert np.any(iterations % FusionParams().R == 0)  # some repeats counted (a fixed point)
    assert np.unique(runs.sizes[runs.shared]).size > 1


def test_pairwise_sum_is_numpys():
    """``pairwise_sum`` adds in numpy's order: as np.add.reduceat after a segment's first
    term, and as a row sum over axis 1, for lengths across its 8- and 128-term blocks."""
    rng = np.random.default_rng(3)
    for n in [*range(1, 40), 127, 128, 129, 136, 255, 256, 257, 600, 1031]:
        a = rng.random(n + 5) * 10.0 ** rng.integers(-6, 6, n + 5)
        lo = int(rng.integers(0, 5))
        want = np.add.reduceat(a, [lo, lo + n])[0] if lo + n < a.size else np.add.reduceat(a, [lo])[0]
        assert a[lo] + pairwise_sum(a, lo + 1, lo + n) == want, n
        rows = rng.random((3, n)) * 10.0 ** rng.integers(-6, 6, (3, n))
        assert [pairwise_sum(r, 0, n) for r in rows] == list(rows.sum(axis=1)), n


def test_a_wrong_sum_order_would_be_caught():
    """The sums above are order-sensitive: left-to-right addition differs from numpy's."""
    rng = np.random.default_rng(5)
    a = rng.random(200) * 10.0 ** rng.integers(-8, 8, 200)
    assert sum(a[1:], a[0]) != np.add.reduceat(a, [0])[0]


@pytest.mark.parametrize("rule", ["mp", "tmp"])
def test_a_changed_input_changes_the_answer(rule):
    """The comparison is sharp: one particle moved by 1 ulp changes the oracle's fused map."""
    maps = CASES["random"]
    moved = maps[0].positions.copy()
    moved[0, 0, 0] = np.nextafter(moved[0, 0, 0], np.float32(np.inf))
    other = [replace(maps[0], positions=moved), *maps[1:]]
    got, want = RULES[rule](other, FusionParams()), reweight_oracle.RULES[rule](maps, FusionParams())
    assert not np.array_equal(got.weights, want.weights)
