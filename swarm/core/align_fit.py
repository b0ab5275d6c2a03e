"""Weighted least squares of a rigid 2-D transform between matched landmarks, and the near-miss
count that scores it (``swarm.core.align``'s refinement step; docs/alignment.md, step 3)."""
from __future__ import annotations

import numpy as np

from swarm.core.align_types import AlignParams, Fit, MapPoints
from swarm.core.frame_graph import Rigid2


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
