"""The rigid 2-D transform T_ab between two robots' landmark maps, searched in one round.

T_ab (``Rigid2``) takes robot b's frame into robot a's: p_a = R p_b + t. Maps are
``MapPoints``: local estimates (eq. 15) with covariances inflated as in
``swarm.core.fusion.association`` (FastSLAM's are overconfident): S = spread + mean
covariance + sigma_floor^2 I. ``align_round``: (1) hypotheses from two correspondences
each: by id, drawn pairs of equal-id landmarks; without ids, drawn pairs of b's
landmarks against every pair of a's whose distance agrees within ``pair_tolerance``,
kept if one of b's ``verify`` nearest other landmarks agrees too (a triangle);
(2) RANSAC score sum min(d^2, gate) over b's landmarks (by id: the candidates), d^2
under isotropic covariances; (3) the ``refine`` best distinct hypotheses are refined:
gated one-to-one association (optimal assignment), then weighted least squares
(``fit_rigid``: weighted Kabsch, Gauss-Newton on sum r^T (S_a + R S_b R^T)^-1 r) and
scored with the near misses (``count_conflicts``) added; the best (lowest cost) and its
best rival are returned. ``swarm.core.align_accept`` decides over rounds whether to
believe it; docs/alignment.md.
"""
from __future__ import annotations

import numpy as np

from swarm.core.align_fit import assign, count_conflicts, d2_pairs, fit_rigid
from swarm.core.align_types import AlignParams, Fit, MapPoints, RoundAlignment, local_points, map_points
from swarm.core.frame_graph import Rigid2, same_transform
from swarm.core.fusion.association import mahalanobis2

__all__ = ["AlignParams", "Fit", "MapPoints", "RoundAlignment", "align_round", "assign", "count_conflicts",
           "d2_pairs", "fit_rigid", "local_points", "map_points"]

def _from_pairs(a1: np.ndarray, a2: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transforms mapping segments b1-b2 onto a1-a2, all (H, 2): theta (H,) [rad], t (H, 2) [m].

    theta = atan2(a2 - a1) - atan2(b2 - b1); t = (a1 + a2) / 2 - R (b1 + b2) / 2.
    """
    da, db = a2 - a1, b2 - b1
    theta = np.arctan2(da[:, 1], da[:, 0]) - np.arctan2(db[:, 1], db[:, 0])
    return theta, 0.5 * (a1 + a2) - _moved(theta, np.zeros_like(a1), 0.5 * (b1 + b2)[:, None])[:, 0]


def _moved(theta: np.ndarray, t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """R(theta_h) xy_hk + t_h for H transforms; xy (K, 2) or (H, K, 2) [m]: (H, K, 2)."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x, y = xy[..., 0], xy[..., 1]
    return np.stack((c * x - s * y + t[:, :1], s * x + c * y + t[:, 1:]), axis=2)


def _nearest_d2(moved: np.ndarray, var_b: np.ndarray, a: MapPoints, prm: AlignParams) -> np.ndarray:
    """min(d^2, gate), (H, K): d^2 = |z - a_l|^2 / (var_a,l + var_b) to the nearest a landmark l;
    moved (H, K, 2) [m], var_b (K,) or (H, K) [m^2]."""
    sq = (moved ** 2).sum(axis=2)[..., None] + (a.xy ** 2).sum(axis=1) - 2.0 * moved @ a.xy.T  # |z - a|^2
    return np.minimum((sq / (a.iso + np.broadcast_to(var_b, moved.shape[:2])[..., None])).min(axis=2), prm.gate_d2)


def _seeds_nn(a: MapPoints, b: MapPoints, prm: AlignParams, rng: np.random.Generator) -> np.ndarray:
    """Seed correspondences (H, 4) = (i, k, j, m): a's landmarks i, k for b's j, m (distances agree)."""
    db = np.linalg.norm(b.xy[:, None] - b.xy[None], axis=2)
    j, m = np.nonzero(np.triu((db >= prm.min_baseline) & (db <= prm.max_baseline), 1))
    if j.size > prm.samples:
        pick = np.sort(rng.choice(j.size, prm.samples, replace=False))
        j, m = j[pick], m[pick]
    da = np.linalg.norm(a.xy[:, None] - a.xy[None], axis=2)
    s, i, k = np.nonzero(np.abs(da[None] - db[j, m][:, None, None]) <= prm.pair_tolerance)  # |d_a - d_b| <= tol
    ok = i != k
    return np.stack((i[ok], k[ok], j[s[ok]], m[s[ok]]), axis=1)


def _verified(seeds: np.ndarray, a: MapPoints, b: MapPoints, prm: AlignParams) -> np.ndarray:
    """The ``keep`` seeds best supported by the ``verify`` b landmarks nearest to b's landmark j."""
    theta, t = _from_pairs(a.xy[seeds[:, 0]], a.xy[seeds[:, 1]], b.xy[seeds[:, 2]], b.xy[seeds[:, 3]])
    db = np.linalg.norm(b.xy[:, None] - b.xy[None], axis=2)
    near = np.argsort(db, axis=1, kind="stable")[:, 1:prm.verify + 1][seeds[:, 2]]  # (H, V)
    d2 = _nearest_d2(_moved(theta, t, b.xy[near]), b.iso[near], a, prm)
    support = ((d2 < prm.gate_d2) & (near != seeds[:, 3:4])).sum(axis=1)
    order = np.argsort(-support, kind="stable")[:prm.keep]
    return seeds[order[support[order] >= 1]]


def _hypotheses(a: MapPoints, b: MapPoints, prm: AlignParams, rng: np.random.Generator,
                by_id: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scored hypotheses: theta (H,) [rad], t (H, 2) [m], cost (H,) = sum min(d^2, gate) (lower is better)."""
    if not by_id:
        seeds = _verified(_seeds_nn(a, b, prm, rng), a, b, prm)
        theta, t = _from_pairs(a.xy[seeds[:, 0]], a.xy[seeds[:, 1]], b.xy[seeds[:, 2]], b.xy[seeds[:, 3]])
        return theta, t, _nearest_d2(_moved(theta, t, b.xy), b.iso, a, prm).sum(axis=1)
    ia, ib = a.common(b)
    p, q = np.triu_indices(ia.size, 1)
    if p.size > prm.samples:
        pick = np.sort(rng.choice(p.size, prm.samples, replace=False))
        p, q = p[pick], q[pick]
    dist_a = np.linalg.norm(a.xy[ia[p]] - a.xy[ia[q]], axis=1)
    dist_b = np.linalg.norm(b.xy[ib[p]] - b.xy[ib[q]], axis=1)
    ok = (np.abs(dist_a - dist_b) <= prm.pair_tolerance) & (dist_b >= prm.min_baseline)
    theta, t = _from_pairs(a.xy[ia[p[ok]]], a.xy[ia[q[ok]]], b.xy[ib[p[ok]]], b.xy[ib[q[ok]]])
    diff = _moved(theta, t, b.xy[ib]) - a.xy[ia][None]
    d2 = np.einsum("hki,hki->hk", diff, diff) / (a.iso[ia] + b.iso[ib])[None]
    return theta, t, np.minimum(d2, prm.gate_d2).sum(axis=1)


def _associate(t: Rigid2, a: MapPoints, b: MapPoints, prm: AlignParams, by_id: bool) -> np.ndarray:
    """Gated one-to-one correspondences (n, 2) = (index in a, index in b) under ``t``."""
    moved, cov = t.apply(b.xy), t.rotate_covariances(b.cov)
    if by_id:
        ia, ib = a.common(b)
        ok = d2_pairs(a.xy[ia], a.cov[ia], moved[ib], cov[ib]) <= prm.gate_d2
        return np.stack((ia[ok], ib[ok]), axis=1)
    rows, cols = assign(mahalanobis2(moved, cov, a.xy, a.cov), prm.gate_d2)  # rows: b, cols: a
    return np.stack((cols, rows), axis=1)


def _refine(t: Rigid2, a: MapPoints, b: MapPoints, prm: AlignParams, by_id: bool) -> Fit | None:
    """Associate, then weighted least squares, up to ``prm.iterations`` times; None below 2 pairs."""
    fit, candidates = None, a.common(b)[0].size if by_id else b.count
    for _ in range(prm.iterations):
        pairs = _associate(t, a, b, prm, by_id)
        if pairs.shape[0] < 2 or (fit is not None and np.array_equal(pairs, fit.pairs)):
            break
        fit = fit_rigid(a, b, pairs, prm, candidates)
        t = fit.transform
    return fit


def _distinct(t: Rigid2, others: list[Rigid2], centre: np.ndarray, prm: AlignParams) -> bool:
    """True when ``t`` is not ``same_transform`` as any of ``others``."""
    return not any(same_transform(o, t, centre, prm.distinct_m, prm.distinct_deg) for o in others)


def _rival(f: Fit, best: Fit, prm: AlignParams) -> bool:
    """A distinct explanation of the maps: a transform distinct from the best's, sharing fewer
    than half of its pairs with the best (else a worse fit of the best's own matches)."""
    shared = len(set(map(tuple, f.pairs.tolist())) & set(map(tuple, best.pairs.tolist())))
    return _distinct(f.transform, [best.transform], best.centre, prm) and 2 * shared < f.pairs.shape[0]


def align_round(a: MapPoints, b: MapPoints, prm: AlignParams, rng: np.random.Generator,
                by_id: bool) -> RoundAlignment:
    """Search T_ab, robot b's frame into robot a's (module doc). rng : the RANSAC draws."""
    candidates = a.common(b)[0].size if by_id else b.count
    if min(a.count, b.count, candidates) < 2:
        return RoundAlignment(None, None, 0, candidates)
    theta, t, cost = _hypotheses(a, b, prm, rng, by_id)
    centre, picked = b.xy.mean(axis=0), []
    for h in np.argsort(cost, kind="stable"):
        cand = Rigid2.from_array((theta[h], t[h, 0], t[h, 1]))
        if _distinct(cand, picked, centre, prm):
            picked.append(cand)
        if len(picked) == prm.refine:
            break
    fits = sorted((f for f in (_refine(p, a, b, prm, by_id) for p in picked) if f is not None),
                  key=lambda f: (f.cost, -f.inliers))
    if not fits:
        return RoundAlignment(None, None, int(theta.size), candidates)
    others = [f for f in fits[1:] if _rival(f, fits[0], prm)]
    return RoundAlignment(fits[0], others[0] if others else None, int(theta.size), candidates)
