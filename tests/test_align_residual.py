"""The residual test of swarm.core.align_accept (rule 3) on fits built like the dissected ones of
docs/alignment.md ("The wrong transforms of swarm-5, looked at"): the turned-square chance fit of
swarm-5 seed 19 had 9 pairs, a mean squared Mahalanobis residual of 3.3 per pair and 2 near
misses; the right fits of that pair 0.01-0.27 per pair and none. Covariances as the aligner gets
them from FastSLAM (0.05 m, floored by 0.3 m per map: inflated)."""
from __future__ import annotations

import numpy as np
import pytest

from swarm.core.align import AlignParams, MapPoints, RoundAlignment, fit_rigid, local_points
from swarm.core.align_accept import AcceptParams, Reject, residual_test, round_verdict
from swarm.core.frame_graph import Rigid2

PRM, ACC = AlignParams(), AcceptParams()
N_PAIRS, SHIFT_M = 9, 3.0  # the near misses: a's extra landmarks, b's 3 m away (d2 ~ 49 > gate, < coverage 8 m)


def points(xy: np.ndarray) -> MapPoints:
    """Landmarks xy (L, 2) [m] with FastSLAM's 0.05 m covariance and the 0.3 m floor."""
    return local_points(np.arange(len(xy)), xy, np.tile(np.eye(2) * 0.05 ** 2, (len(xy), 1, 1)), PRM.sigma_floor)


def fit_with(rng: np.random.Generator, per_pair: float, near_misses: int):
    """A fit of N_PAIRS matched landmarks whose mean d2 is ``per_pair`` (the noise rescaled until it
    is), with ``near_misses`` extra landmarks of a, each with one of b 3 m away, left unmatched.
    Returns (fit, RoundAlignment: the fit, no rival)."""
    xy = np.stack((np.arange(N_PAIRS) * 9.0, rng.uniform(0.0, 20.0, N_PAIRS)), axis=1)  # 9 m apart in x
    extra = np.stack((-40.0 - 20.0 * np.arange(near_misses), np.full(near_misses, 60.0)), axis=1)
    t_ab = Rigid2(0.7, 12.0, -5.0)
    noise, pairs = rng.normal(size=(N_PAIRS, 2)), np.tile(np.arange(N_PAIRS)[:, None], (1, 2))
    a = points(np.vstack((xy, extra)))
    scale = 0.3
    for _ in range(6):  # d2 is quadratic in the noise: rescale to the wanted mean
        b = points(t_ab.inverse().apply(np.vstack((xy + scale * noise, extra + (SHIFT_M, 0.0)))))
        fit = fit_rigid(a, b, pairs, PRM, b.count)
        scale *= np.sqrt(per_pair / (fit.chi2 / N_PAIRS))
    return fit, RoundAlignment(fit, None, 1, b.count)


@pytest.mark.parametrize("seed", range(5))
def test_chance_fit_with_near_misses_is_rejected_right_fits_pass(seed):
    """Like seed 19's wrong fit (9 pairs, 3.3 per pair, 2 near misses): rejected for its residual.
    Each half alone passes: the same residual without near misses (within the nominal model: maps
    whose noise is at the floor give up to 2.5 per pair, test_align (a)), and a right fit's
    residual (0.1 per pair) with the same 2 near misses."""
    rng = np.random.default_rng([seed, 19])
    fit, r = fit_with(rng, 3.3, 2)
    assert abs(fit.chi2 / N_PAIRS - 3.3) < 0.05 and fit.inliers == N_PAIRS and fit.conflicts == 2
    assert fit.conflicts <= ACC.conflict_fraction * fit.inliers  # rule 2 lets it through
    assert round_verdict(r, PRM, ACC)[0] is Reject.RESIDUAL
    statistic, bound = residual_test(fit, PRM, ACC)
    assert statistic > bound and fit.chi2 <= bound  # the pairs alone are within the bound
    for per_pair, near in ((3.3, 0), (0.1, 2)):
        fit, r = fit_with(np.random.default_rng([seed, 19]), per_pair, near)
        assert fit.conflicts == near and fit.inliers == N_PAIRS
        assert round_verdict(r, PRM, ACC)[0] is None, f"{per_pair} per pair, {near} near misses"


def test_residual_test_counts_each_near_miss_at_the_gate():
    """statistic = chi2 + gate k, bound = chi-square quantile (residual_p) of 2 (n + k) - 3 dof."""
    fit, _ = fit_with(np.random.default_rng(7), 1.0, 3)
    statistic, bound = residual_test(fit, PRM, ACC)
    assert statistic == pytest.approx(fit.chi2 + 3 * PRM.gate_d2)
    assert bound == pytest.approx(46.80, rel=0.005)  # chi2_0.999(2 (9 + 3) - 3 = 21) = 46.80 (tables)
