"""Weighted geometric median by Weiszfeld's algorithm, batched (paper eqs. 6-8).

The geometric median of points x_p with weights w_p minimises f(y) = sum_p w_p |x_p - y|.
Weiszfeld's iteration (paper eq. 7) is y' = sum_p (w_p / d_p) x_p / sum_p (w_p / d_p),
d_p = |x_p - y|. It is undefined when the iterate lands on a data point (d_p = 0), which
is common with FastSLAM particles (resampling copies a particle's landmark exactly).
The Vardi-Zhang (2000) modification handles it without an epsilon: with eta the weight
sitting on the iterate, s = sum_{d_p > 0} w_p / d_p, T the Weiszfeld point of the other
points and R = sum_{d_p > 0} w_p (x_p - y) / d_p = s (T - y) their pull (r = |R|),

    y' = (1 - gamma) T + gamma y,   gamma = min(1, eta / r),

and y is the median exactly when r <= eta. Each step decreases f.

Newton acceleration (``newton=True``, the default): Weiszfeld is a gradient step -R
scaled by 1/s, where s I bounds the Hessian H = sum_p (w_p / d_p)(I - u_p u_p^T) from
above; in 2-D tr(H) = s, so when the points are spread along a line (two robots' clouds
side by side) one eigenvalue of H is tiny and Weiszfeld crawls along the flat valley and
may stop short of the optimum. Off the data points each iteration therefore also forms the
Newton point y + H^-1 R and takes it. If f went
up at the next evaluation, that step is undone: the data point the last accepted
iterate was drawn to is tried once (Newton's quadratic model fails at a median sitting
on a data point, where Weiszfeld converges only linearly), then the Newton step is
backtracked (and later ones clipped to a trust radius), and last the Vardi-Zhang step,
which always descends; f decreases over accepted iterates and the fixed point is the
same (iteration counts and distances measured: docs/design.md section 5).
``newton=False`` is plain Weiszfeld-Vardi-Zhang.

The iteration itself is ``swarm.core.fusion.weiszfeld``, a compiled kernel
(``swarm.core.fusion.kernel_median``) that iterates each set on its own and records a set's
result when its step drops below tol; the numpy batch version it replaced is kept as its
oracle in tests/weiszfeld_oracle.py.
"""
from __future__ import annotations

import numpy as np

from swarm.core.fusion.weiszfeld import COINCIDE, weiszfeld

__all__ = ["COINCIDE", "geometric_median", "vertex_medians", "weighted_mean", "weiszfeld",
           "weiszfeld_weights"]

SMALL_SET = 16  # sets of at most this many points get the exact vertex test first


def _check(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert to float64; weights renormalised per set."""
    x = np.asarray(points, dtype=float)
    w = np.asarray(weights, dtype=float)
    if x.ndim != 3 or x.shape[2] != 2 or w.shape != x.shape[:2]:
        raise ValueError(f"points (B, P, 2) and weights (B, P) expected, got {x.shape}, {w.shape}")
    if np.any(w < 0):
        raise ValueError("weights must be >= 0")
    total = w.sum(axis=1)
    if np.any(total <= 0):
        raise ValueError("every point set needs a positive total weight")
    return x, w / total[:, None]


def weighted_mean(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean of each set, (B, 2) [m]; points (B, P, 2) [m], weights (B, P)."""
    x, w = _check(points, weights)
    return np.einsum("bp,bpk->bk", w, x)


def vertex_medians(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which sets have their median on a data point, and that point (O(P^2) per set).

    x_p is a median iff the pull of the other points |sum_{q: x_q != x_p} w_q u_pq|
    (u_pq the unit vector from x_p to x_q) is at most the weight sitting on x_p
    (the Vardi-Zhang optimality condition). x : (B, P, 2) [m]; w : (B, P) >= 0.
    Returns (found (B,) bool, point (B, 2) [m], the first optimal point, else 0).
    """
    diff = x[:, None, :, :] - x[:, :, None, :]  # [b, p, q] = x_q - x_p
    dist = np.linalg.norm(diff, axis=3)
    apart = dist > COINCIDE
    unit = diff / np.where(apart, dist, 1.0)[..., None] * apart[..., None]
    pull = np.linalg.norm(np.einsum("bq,bpqk->bpk", w, unit), axis=2)
    on_p = np.einsum("bq,bpq->bp", w, ~apart)  # weight sitting on x_p (duplicates too)
    optimal = (w > 0) & (pull <= on_p)
    first = np.argmax(optimal, axis=1)
    return optimal.any(axis=1), x[np.arange(x.shape[0]), first]


def geometric_median(points: np.ndarray, weights: np.ndarray, tol: float = 1e-4,
                     max_iter: int = 100, start: np.ndarray | None = None,
                     newton: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Weighted geometric medians of a batch of point sets (paper eqs. 6-8).

    points : (B, P, 2) [m]; weights : (B, P) >= 0, zeros are padding (each set needs
    a positive total). tol : stop a set once its iterate moves less than tol [m].
    max_iter : iteration cap. start : (B, 2) initial iterates [m]; default the
    weighted mean. newton : Newton-accelerated (default) or plain Vardi-Zhang steps.
    Sets of at most SMALL_SET points whose median is a data point (common for a few
    robots' local estimates, where Weiszfeld converges only linearly) are answered
    exactly by ``vertex_medians`` with 0 iterations.
    Returns (medians (B, 2) [m], iterations (B,) int64: steps taken per set).
    """
    x, w = _check(points, weights)
    centre = np.einsum("bp,bpk->bk", w, x)  # the weighted mean, also the default start
    y0 = centre if start is None else np.asarray(start, dtype=float)
    found = np.zeros(x.shape[0], dtype=bool)
    medians, iterations = np.empty_like(centre), np.zeros(x.shape[0], dtype=np.int64)
    if x.shape[1] <= SMALL_SET:
        found, medians = vertex_medians(x, w)
    rest = np.flatnonzero(~found)
    px = x[rest, :, 0] - centre[rest, :1]  # centred: the sums lose no digits to the offset
    py = x[rest, :, 1] - centre[rest, 1:]
    y, iterations[rest] = weiszfeld(px, py, w[rest], y0[rest] - centre[rest], tol, max_iter,
                                    newton)
    medians[rest] = y + centre[rest]
    return medians, iterations


def weiszfeld_weights(points: np.ndarray, weights: np.ndarray,
                      median: np.ndarray) -> np.ndarray:
    """Effective weight of each point in its median, (B, P), rows sum to 1.

    At the Weiszfeld fixed point y = sum_p (w_p / d_p) x_p / sum_p (w_p / d_p), so the
    median is the average of the points with weights proportional to w_p / d_p; when y
    sits on data points, their shares of w are used instead.
    points : (B, P, 2) [m]; weights : (B, P); median : (B, 2) [m].
    """
    x, w = _check(points, weights)
    d = np.linalg.norm(x - median[:, None, :], axis=2)
    on_point = (d <= COINCIDE) & (w > 0)
    inv = np.divide(w, d, out=np.zeros_like(d), where=d > COINCIDE)
    eff = np.where(on_point.any(axis=1, keepdims=True), np.where(on_point, w, 0.0), inv)
    return eff / eff.sum(axis=1, keepdims=True)
