"""The compiled Weiszfeld iteration (swarm.core.fusion.kernel_median, through ``weiszfeld``) against
its oracle, the numpy batch iteration it replaced (tests/weiszfeld_oracle.py).

Tolerance 1e-9 m per median: the two run the same steps, but the kernel sums each set's points
one after another while numpy sums in blocks (pairwise / BLAS order), and a few formulas are
rounded differently (y + R / s vs y + (1 / s) R when another set sits on a data point; an
unclipped vs a clip-by-1.0 Newton step). Those are 1e-16 relative differences per sum; the
iteration contracts, so on these ~1 m sets they stay orders of magnitude below 1e-9 m, while
any different decision (another step kind, a different stop) moves a median by ~tol = 1e-4 m.
"""
from __future__ import annotations

import numpy as np
import pytest
import weiszfeld_oracle as oracle

from swarm.core.fusion import kernel_median
from swarm.core.fusion import weiszfeld as weiszfeld_module
from swarm.core.fusion.weiszfeld import weiszfeld

P = 120  # points per set, real ones first, then zero-weight padding
TOL = 1e-9  # [m] kernel vs oracle, per median (see the module docstring)


def _collapsed(rng, n):
    """2-5 robots whose clouds are 1-3 distinct points repeated (FastSLAM resampling copies)."""
    robots = rng.integers(2, 6)
    owner = np.sort(rng.integers(0, robots, n))
    centres = rng.normal(0.0, 0.5, (robots, 2))
    pts = np.empty((n, 2))
    for c in range(robots):
        rows = np.flatnonzero(owner == c)
        distinct = centres[c] + rng.normal(0.0, 0.05, (rng.integers(1, 4), 2))
        pts[rows] = distinct[rng.integers(0, len(distinct), rows.size)]
    return pts, rng.random(n)


def _two_clouds(rng, n):
    """Two tight clouds 0.5-2 m apart, nearly equal weights (Weiszfeld's flat valley)."""
    half = n // 2
    gap = rng.uniform(0.5, 2.0) * np.array([np.cos(a := rng.uniform(0, np.pi)), np.sin(a)])
    pts = rng.normal(0.0, rng.uniform(1e-3, 1e-2), (n, 2))
    pts[half:] += gap
    w = np.where(np.arange(n) < half, 0.52 / half, 0.48 / (n - half))
    return pts, w * rng.uniform(0.95, 1.05, n)


def _one_point(rng, n):
    """A single point repeated (a collapsed cloud), or one real point among padding."""
    pts = np.tile(rng.normal(0.0, 0.5, 2), (n, 1))
    return pts, (rng.random(n) if rng.random() < 0.5 else np.eye(1, n)[0])


def _spread(rng, n):
    """A spread cloud with random weights, a few far outliers."""
    pts = rng.normal(0.0, rng.uniform(0.05, 0.4), (n, 2))
    pts[: rng.integers(0, 4)] += rng.normal(0.0, 5.0, 2)
    return pts, rng.random(n)


MAKERS = (_collapsed, _two_clouds, _one_point, _spread)


def make_batch(seed, sets=48):
    """px, py, w (sets, P) and the weighted-mean starts (sets, 2): every kind, random padding."""
    rng = np.random.default_rng(seed)
    px, py, w = np.zeros((sets, P)), np.zeros((sets, P)), np.zeros((sets, P))
    for b in range(sets):
        n = int(rng.integers(1, P + 1)) if rng.random() < 0.5 else P
        pts, wb = MAKERS[b % len(MAKERS)](rng, n)
        px[b, :n], py[b, :n], w[b, :n] = pts[:, 0], pts[:, 1], wb / wb.sum()
        if n < P and rng.random() < 0.5:  # padding off the origin (it must not matter)
            px[b, n:], py[b, n:] = rng.normal(0.0, 1.0, (2, P - n))
    start = np.stack((np.einsum("bp,bp->b", w, px), np.einsum("bp,bp->b", w, py)), axis=1)
    return px, py, w, start


def objective(px, py, w, y):
    """f(y) = sum_p w_p |x_p - y| per set, (B,) [m] (eq. 6)."""
    return np.einsum("bp,bp->b", w, np.hypot(px - y[:, :1], py - y[:, 1:]))


def _undo_kinds(monkeypatch):
    """Record which step kinds the oracle's safeguard chose (SNAP, NEWTON backtrack, VZ)."""
    kinds, undo = set(), oracle._undo

    def spy(work, uphill, proposal, kind):
        undo(work, uphill, proposal, kind)
        kinds.update(kind[uphill].tolist())

    monkeypatch.setattr(oracle, "_undo", spy)
    return kinds


@pytest.mark.parametrize("newton", [True, False])
def test_kernel_equals_oracle(newton, monkeypatch):
    kinds, counts = _undo_kinds(monkeypatch), []
    for seed in range(12):
        px, py, w, start = make_batch(seed)
        want, want_k = oracle.weiszfeld(px, py, w, start, 1e-4, 100, newton)
        got, got_k = weiszfeld(px, py, w, start, 1e-4, 100, newton)
        assert np.abs(got - want).max() <= TOL, seed
        np.testing.assert_array_equal(got_k, want_k, err_msg=f"seed {seed}")
        counts.append(want_k)
    counts = np.concatenate(counts)
    assert counts.min() == 1 and counts.max() == 100  # from a start on the median to the cap
    if newton:  # the batches reach every branch of the safeguard
        assert kinds == {oracle.VZ, oracle.NEWTON, oracle.SNAP}


@pytest.mark.parametrize("max_iter", [0, 1, 2, 3, 5])
def test_iteration_cap_equals_oracle(max_iter):
    px, py, w, start = make_batch(7)
    want, want_k = oracle.weiszfeld(px, py, w, start, 1e-6, max_iter)
    got, got_k = weiszfeld(px, py, w, start, 1e-6, max_iter)
    assert np.abs(got - want).max() <= TOL
    np.testing.assert_array_equal(got_k, want_k)


def test_random_starts_and_tight_tolerance_equal_oracle():
    px, py, w, _ = make_batch(11)
    start = np.random.default_rng(12).normal(0.0, 2.0, (px.shape[0], 2))
    want, want_k = oracle.weiszfeld(px, py, w, start, 1e-8, 200)
    got, got_k = weiszfeld(px, py, w, start, 1e-8, 200)
    assert np.abs(got - want).max() <= TOL
    np.testing.assert_array_equal(got_k, want_k)


def test_median_is_optimal():
    """f at the kernel's median is not above f at perturbations of 1e-5 m in 16 directions."""
    px, py, w, start = make_batch(5)
    y, _ = weiszfeld(px, py, w, start, 1e-12, 500)
    f = objective(px, py, w, y)
    for a in np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False):
        moved = y + 1e-5 * np.array([np.cos(a), np.sin(a)])
        assert np.all(f <= objective(px, py, w, moved) * (1.0 + 1e-12) + 1e-15)


def test_collapsed_cloud_returns_its_point_exactly():
    """A cloud that is one point repeated has that point as its median, to the bit."""
    pts = np.tile([[0.3, -1.7]], (1, 50, 1))
    w = np.random.default_rng(3).random((1, 50))
    y, k = weiszfeld(pts[..., 0], pts[..., 1], w / w.sum(), np.array([[0.3, -1.7]]), 1e-4, 100)
    np.testing.assert_array_equal(y, [[0.3, -1.7]])
    assert k[0] == 1


def test_inputs_untouched_and_empty_batch():
    px, py, w, start = make_batch(9, sets=6)
    copies = [a.copy() for a in (px, py, w, start)]
    weiszfeld(px, py, w, start, 1e-4, 100)
    for a, b in zip((px, py, w, start), copies):
        np.testing.assert_array_equal(a, b)
    y, k = weiszfeld(np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 2)), 1e-4, 100)
    assert y.shape == (0, 2) and k.shape == (0,)


def test_coincide_is_the_kernels():
    """weiszfeld.COINCIDE repeats the kernel's constant (so that importing it needs no numba)."""
    assert weiszfeld_module.COINCIDE == kernel_median.COINCIDE == oracle.COINCIDE
