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

from dataclasses import dataclass

import numpy as np

from swarm.core.frame_graph import Rigid2, same_transform
from swarm.core.fusion.association import association_covariances, gate_threshold, mahalanobis2
from swarm.core.fusion.types import RobotMap, local_estimates


@dataclass(frozen=True)
class AlignParams:
    """Search and acceptance parameters (measured figures in docs/alignment.md).

    sigma_floor : drift floor per map [m]: after the best rigid fit, FastSLAM maps of
        paper-square / swarm-5 differ by 0.03-0.47 m RMS per axis (max 0.9 m).
    gate : chi-square (2 dof) probability of a landmark match. samples : pairs drawn.
    min_baseline, max_baseline, pair_tolerance [m] : seed pairs' lengths and how well
        their distances must agree. verify, keep : triangle check (nn). refine : distinct
        hypotheses refined; iterations : association + fit rounds.
    distinct_m [m], distinct_deg [deg] : two transforms differ when they move b's landmark
        centre farther apart or turn more (also the round-to-round agreement tolerance).
    coverage_m [m], conflict_cost : a conflict is a near miss, an unmatched landmark of one
        map within coverage_m of an unmatched one of the other (``count_conflicts``); each
        adds conflict_cost to a fit's cost.
    """

    sigma_floor: float = 0.3
    gate: float = 0.999
    samples: int = 150
    min_baseline: float = 5.0
    max_baseline: float = 40.0
    pair_tolerance: float = 1.5
    verify: int = 4
    keep: int = 300
    refine: int = 6
    iterations: int = 3
    distinct_m: float = 2.0
    distinct_deg: float = 3.0
    coverage_m: float = 8.0
    conflict_cost: float = 13.8

    @property
    def gate_d2(self) -> float:
        """The gate on d^2: -2 ln(1 - gate) (13.8 at 0.999)."""
        return gate_threshold(self.gate)


@dataclass(frozen=True)
class MapPoints:
    """A map as alignment sees it: ids (L,), xy (L, 2) [m], cov (L, 2, 2) inflated [m^2]."""

    ids: np.ndarray
    xy: np.ndarray
    cov: np.ndarray

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])

    @property
    def iso(self) -> np.ndarray:
        """Isotropic variance per landmark, trace(S) / 2, (L,) [m^2] (rotation-invariant)."""
        return 0.5 * np.trace(self.cov, axis1=1, axis2=2)

    def common(self, other: MapPoints) -> tuple[np.ndarray, np.ndarray]:
        """Indices (ia, ib) of the ids both maps hold, in id order."""
        _, ia, ib = np.intersect1d(self.ids, other.ids, assume_unique=True, return_indices=True)
        return ia, ib


def map_points(m: RobotMap, sigma_floor: float) -> MapPoints:
    """A RobotMap's local estimates and S = spread + mean covariance + floor^2 I."""
    return MapPoints(m.ids, local_estimates(m), association_covariances(m, sigma_floor))


def local_points(ids: np.ndarray, xy: np.ndarray, cov: np.ndarray, sigma_floor: float) -> MapPoints:
    """Local estimates xy (L, 2) [m] with mixture covariances cov (L, 2, 2) (a LocalMap's) + floor^2 I."""
    return MapPoints(np.asarray(ids, dtype=np.int64), np.asarray(xy, dtype=float),
                     np.asarray(cov, dtype=float) + sigma_floor ** 2 * np.eye(2))


@dataclass(frozen=True)
class Fit:
    """A refined hypothesis. pairs (n, 2) : (index in a, index in b); d2 (n,) their squared
    Mahalanobis residuals; covariance (3, 3) of (theta, tx, ty) [rad, m]; inliers : pairs with
    d2 <= gate; chi2 : sum d2; conflicts : ``count_conflicts``; cost : sum min(d2, gate) + gate
    per unmatched candidate + conflict_cost per conflict; centre (2,) : mean of b's matched
    landmarks in b's frame [m]."""

    transform: Rigid2
    covariance: np.ndarray
    pairs: np.ndarray
    d2: np.ndarray
    inliers: int
    chi2: float
    conflicts: int
    cost: float
    centre: np.ndarray


@dataclass(frozen=True)
class RoundAlignment:
    """One round's search: best : the best fit (None without hypotheses); second : the best fit
    distinct from it (None if there is none); hypotheses : how many were scored; candidates :
    b's landmarks (by id: the shared ids) a fit's cost is summed over."""

    best: Fit | None
    second: Fit | None
    hypotheses: int
    candidates: int


def _rotations(theta: float) -> tuple[np.ndarray, np.ndarray]:
    """R(theta) and dR/dtheta, (2, 2) each."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]]), np.array([[-s, -c], [c, -s]])


def _kabsch(pa: np.ndarray, pb: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted Kabsch in 2-D: (theta, tx, ty) minimising sum w |a - R b - t|^2; pa, pb (n, 2), w (n,)."""
    ca, cb = w @ pa / w.sum(), w @ pb / w.sum()
    qa, qb = pa - ca, pb - cb
    theta = np.arctan2(w @ (qa[:, 1] * qb[:, 0] - qa[:, 0] * qb[:, 1]), w @ np.einsum("ni,ni->n", qa, qb))
    return np.concatenate(([theta], ca - _rotations(theta)[0] @ cb))  # t = c_a - R c_b


def _linearise(x: np.ndarray, pa, pb, sa, sb) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residuals r = a - R b - t (n, 2), weights W = (S_a + R S_b R^T)^-1 (n, 2, 2), J = dr/dx (n, 2, 3)."""
    rot, d_rot = _rotations(x[0])
    r = pa - pb @ rot.T - x[1:]
    w = np.linalg.inv(sa + rot @ sb @ rot.T)
    jac = np.zeros(pa.shape + (3,))
    jac[:, :, 0] = -pb @ d_rot.T  # dr/dtheta = -R' b
    jac[:, :, 1:] = -np.eye(2)  # dr/dt = -I
    return r, w, jac


def fit_rigid(a: MapPoints, b: MapPoints, pairs: np.ndarray, prm: AlignParams, candidates: int) -> Fit:
    """Weighted least squares T_ab on correspondences ``pairs`` (n >= 2, 2); candidates : for the cost."""
    pa, pb, sa, sb = a.xy[pairs[:, 0]], b.xy[pairs[:, 1]], a.cov[pairs[:, 0]], b.cov[pairs[:, 1]]
    x = _kabsch(pa, pb, 2.0 / np.trace(sa + sb, axis1=1, axis2=2))
    for _ in range(10):
        r, w, jac = _linearise(x, pa, pb, sa, sb)
        info = np.einsum("nki,nkl,nlj->ij", jac, w, jac)  # J^T W J
        step = -np.linalg.solve(info, np.einsum("nki,nkl,nl->i", jac, w, r))  # -(J^T W J)^-1 J^T W r
        x = x + step
        if np.abs(step).max() < 1e-9:
            break
    r, w, jac = _linearise(x, pa, pb, sa, sb)
    d2 = np.einsum("nk,nkl,nl->n", r, w, r)  # r^T W r
    t, gate = Rigid2.from_array(x), prm.gate_d2
    conflicts = count_conflicts(a.xy, t.apply(b.xy), pairs, prm.coverage_m)
    cost = float(np.minimum(d2, gate).sum() + (candidates - pairs.shape[0]) * gate + conflicts * prm.conflict_cost)
    return Fit(t, np.linalg.inv(np.einsum("nki,nkl,nlj->ij", jac, w, jac)), pairs, d2, int(np.sum(d2 <= gate)),
               float(d2.sum()), conflicts, cost, pb.mean(axis=0))


def count_conflicts(za: np.ndarray, zb: np.ndarray, pairs: np.ndarray, coverage: float) -> int:
    """Near misses: unmatched landmarks of a (za (L_a, 2)) with an unmatched landmark of b (zb
    (L_b, 2), in a's frame) within ``coverage`` m, and the same from b; the smaller count.
    pairs (n, 2) : the matched (a, b). Both robots mapped the place and their maps disagree
    there; a lone outlier (its neighbours matched) is no conflict."""
    free_a, free_b = np.ones(za.shape[0], bool), np.ones(zb.shape[0], bool)
    free_a[pairs[:, 0]], free_b[pairs[:, 1]] = False, False
    near = np.linalg.norm(za[free_a][:, None] - zb[free_b][None], axis=2) < coverage  # (free a, free b)
    return int(min(near.any(axis=1).sum(), near.any(axis=0).sum())) if near.size else 0


def d2_pairs(za: np.ndarray, sa: np.ndarray, zb: np.ndarray, sb: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances (n,) of paired points za, zb (n, 2) under sa + sb (n, 2, 2)."""
    diff = za - zb
    return np.einsum("ni,nij,nj->n", diff, np.linalg.inv(sa + sb), diff)


def assign(cost: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal one-to-one assignment (rows, cols) among the entries <= threshold of cost (R, C)."""
    from scipy.optimize import linear_sum_assignment  # lazy: scipy.optimize ~0.45 s, not at cslam start-up

    if cost.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    rows, cols = linear_sum_assignment(np.where(cost <= threshold, cost, 1e6 * (1.0 + threshold)))
    keep = cost[rows, cols] <= threshold
    return rows[keep], cols[keep]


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
