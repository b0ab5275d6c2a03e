"""The batched Weiszfeld-Vardi-Zhang iteration with safeguarded Newton steps (eqs. 6-7).

Works on prepared arrays: point coordinates as separate x and y planes (B, P), weights
(B, P) (zeros = padding), float64. See ``swarm.fusion.median`` for the algorithm.

Speed matters (five medians of 35 x 500 points per fusion round): the planes and the
per-set state are compacted together as sets converge (converged sets stop changing),
scratch buffers are allocated once (temporaries above 128 kB are mmap-ed afresh by
malloc), dot products go through np.vecdot, and the per-step bookkeeping is kept
to few numpy calls because call overhead, not arithmetic, dominates small batches.
"""
from __future__ import annotations

import numpy as np

COINCIDE = 1e-12  # [m] distance at or below which the iterate sits on a data point
VZ, NEWTON, SNAP = 0, 1, 2  # kind of step that produced an iterate


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products over the last axis, (..., P) x (..., P) -> (...) (np.vecdot if any)."""
    return _VECDOT(a, b)


_VECDOT = getattr(np, "vecdot", None) or (lambda a, b: np.einsum("...p,...p->...", a, b))
_dot = rowdot


class Workspace:
    """Reusable float64 buffers for ``weiszfeld`` on up to ``sets`` sets of ``points``.

    Fresh large arrays are slow here (malloc maps them anew and every first touch of a
    page faults), so a caller running several medians of one size (the R reweighting
    iterations of a fusion round) allocates one workspace and passes it to each.
    planes : two (3, sets, points) copies of (px, py, w), ping-ponged on compaction;
    scratch : (6, sets, points) working planes.
    """

    def __init__(self, sets: int, points: int):
        self.planes = np.empty((2, 3, sets, points))
        self.scratch = np.empty((6, sets, points))
        self.ones = np.ones(points)

    def fits(self, sets: int, points: int) -> bool:
        """Whether B = sets point sets of P = points points fit."""
        return self.planes.shape[2] >= sets and self.planes.shape[3] == points


class _Work:
    """The sets still iterating: their planes, iterates and safeguard state.

    rows (m,) original set indices; y (m, 2) current iterates; best_f (m,) objective
    at the last accepted iterate ``accepted`` (m, 2); fallback (m, 2) the Vardi-Zhang
    point from it; kind (m,) how the current iterate was proposed.
    """

    def __init__(self, px, py, w, y: np.ndarray, ws: Workspace):
        n = y.shape[0]
        self.ws, self.side = ws, 0
        ws.planes[0, 0, :n], ws.planes[0, 1, :n], ws.planes[0, 2, :n] = px, py, w
        self.px, self.py, self.w = ws.planes[0, :, :n]
        self.scratch, self.ones = list(ws.scratch[:, :n]), ws.ones
        self.rows, self.y = np.arange(n), y.copy()
        self.best_f = np.full(n, np.inf)
        self.accepted, self.fallback = y.copy(), y.copy()
        self.kind = np.full(n, VZ)

    def keep(self, mask: np.ndarray) -> None:
        """Drop the sets where mask (m,) is False (planes copied to the other buffer)."""
        idx = np.flatnonzero(mask)
        self.side = 1 - self.side
        dest = self.ws.planes[self.side, :, : idx.size]
        for plane, out in zip((self.px, self.py, self.w), dest):
            np.take(plane, idx, axis=0, out=out)
        self.px, self.py, self.w = dest
        for name in ("rows", "y", "best_f", "accepted", "fallback", "kind"):
            setattr(self, name, getattr(self, name)[idx])
        self.scratch = [b[: idx.size] for b in self.scratch]


def _evaluate(work: _Work):
    """Distances and Weiszfeld sums at the current iterates (eqs. 6-7).

    Returns f (m,) objective, s (m,) = sum w/d, pull R (m, 2) = sum (w/d)(x - y),
    eta (m,) weight on the iterate (None when no iterate is on a data point), and the
    (m, P) planes dx, dy, d^2, inv = w/d.
    """
    dx, dy, d, d2, inv = work.scratch[:5]
    np.subtract(work.px, work.y[:, :1], out=dx)
    np.subtract(work.py, work.y[:, 1:], out=dy)
    np.add(np.multiply(dx, dx, out=d), np.multiply(dy, dy, out=inv), out=d2)
    np.sqrt(d2, out=d)
    eta = None
    if d2.min() <= COINCIDE * COINCIDE:  # Vardi-Zhang: weight on the iterate leaves the sums
        on_point = d <= COINCIDE
        eta = np.where(on_point, work.w, 0.0) @ work.ones
        d[on_point], d2[on_point] = COINCIDE, COINCIDE * COINCIDE
        np.divide(work.w, d, out=inv)
        inv[on_point] = 0.0
    else:
        np.divide(work.w, d, out=inv)  # w_p / d_p (eq. 7)
    pull = np.empty((d.shape[0], 2))
    pull[:, 0], pull[:, 1] = _dot(inv, dx), _dot(inv, dy)
    return _dot(work.w, d), inv @ work.ones, pull, eta, (dx, dy, d2, inv)


def _vardi_zhang(y: np.ndarray, s: np.ndarray, pull: np.ndarray, eta) -> np.ndarray:
    """y' = (1 - gamma) T + gamma y, T - y = R / s, gamma = min(1, eta / r), (m, 2) [m]."""
    if eta is None:  # no iterate on a data point: the plain Weiszfeld step (eq. 7)
        return y + pull / s[:, None]
    r = np.hypot(pull[:, 0], pull[:, 1])
    moves = r > eta  # otherwise y is the median (Vardi-Zhang optimality condition)
    gamma = np.minimum(eta / np.where(moves, r, 1.0), 1.0)
    return y + np.where(moves, (1.0 - gamma) / np.where(s > 0, s, 1.0), 0.0)[:, None] * pull


def _newton(work: _Work, s, pull, eta, planes) -> tuple[np.ndarray, np.ndarray]:
    """Newton point y + H^-1 R (m, 2) [m] and where it is usable (m,) bool.

    H = s I - sum_p (w_p / d_p^3) (x_p - y)(x_p - y)^T (the Hessian of eq. 6); usable
    off the data points with det H > 1e-12 s^2 (det H <= s^2 / 4 always).
    """
    dx, dy, d2, inv = planes
    q, qdx = work.scratch[2], work.scratch[5]  # q overwrites d (no longer needed)
    np.divide(inv, d2, out=q)  # w_p / d_p^3
    np.multiply(q, dx, out=qdx)
    sxx, sxy = _dot(qdx, dx), _dot(qdx, dy)
    syy = _dot(np.multiply(q, dy, out=q), dy)
    h11, h22 = s - sxx, s - syy
    det = h11 * h22 - sxy * sxy
    ok = det > 1e-12 * s * s
    if eta is not None:
        ok &= eta == 0.0
    step = np.empty_like(pull)
    step[:, 0] = h22 * pull[:, 0] + sxy * pull[:, 1]
    step[:, 1] = sxy * pull[:, 0] + h11 * pull[:, 1]
    step /= np.where(ok, det, 1.0)[:, None]
    return np.add(work.y, step, out=step), ok


def _attractor(px: np.ndarray, py: np.ndarray, w: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The data point with the largest w_p / |x_p - y| for each set, (m, 2) [m]."""
    d = np.hypot(px - y[:, :1], py - y[:, 1:])
    k = np.argmax(w / np.maximum(d, COINCIDE), axis=1)
    rows = np.arange(y.shape[0])
    return np.stack((px[rows, k], py[rows, k]), axis=1)


def _undo(work: _Work, uphill: np.ndarray, proposal: np.ndarray, kind: np.ndarray) -> None:
    """Replace the proposals of sets whose current iterate raised f (in place).

    After an uphill Newton step try the data point the accepted iterate is drawn to
    (the Newton model fails near a median sitting on a data point); after an uphill
    try of that point, the Vardi-Zhang step from the accepted iterate (always descends).
    """
    rows = np.flatnonzero(uphill)
    after_newton = work.kind[rows] == NEWTON
    snap = _attractor(work.px[rows], work.py[rows], work.w[rows], work.accepted[rows])
    proposal[rows] = np.where(after_newton[:, None], snap, work.fallback[rows])
    kind[rows] = np.where(after_newton, SNAP, VZ)


def _step(work: _Work, newton: bool) -> np.ndarray:
    """Evaluate the current iterates, update the safeguard, return the next (m, 2) [m]."""
    f, s, pull, eta, planes = _evaluate(work)
    y_vz = _vardi_zhang(work.y, s, pull, eta)
    if newton:
        y_newton, ok = _newton(work, s, pull, eta, planes)
        kind = np.where(ok, NEWTON, VZ)
        proposal = y_newton if ok.all() else np.where(ok[:, None], y_newton, y_vz)
    else:
        proposal, kind = y_vz.copy(), np.zeros(f.shape[0], dtype=np.int64)
    uphill = f > work.best_f * (1.0 + 1e-12)  # above rounding noise
    if uphill.any():
        _undo(work, uphill, proposal, kind)
        fine = ~uphill
        work.best_f[fine], work.accepted[fine] = f[fine], work.y[fine]
        work.fallback[fine] = y_vz[fine]
    else:
        work.best_f, work.accepted, work.fallback = f, work.y, y_vz
    work.kind = kind
    return proposal


def weiszfeld(px: np.ndarray, py: np.ndarray, w: np.ndarray, start: np.ndarray,
              tol: float, max_iter: int, newton: bool = True,
              workspace: Workspace | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched Weiszfeld-Vardi-Zhang iteration on prepared arrays (eqs. 6-7).

    px, py : (B, P) float64 coordinates [m], best centred near the medians;
    w : (B, P) float64 weights >= 0 (zeros = padding); start : (B, 2) [m];
    tol [m] : a set stops (and no longer changes) once its step is shorter;
    max_iter : cap (a set still moving then returns the Vardi-Zhang point of its best
    evaluated iterate); newton : propose safeguarded Newton steps; workspace : buffers
    to reuse (default: fresh ones). Inputs are copied, never modified.
    Returns (medians (B, 2) [m], iterations (B,) int64: evaluations per set).
    """
    medians = np.array(start, dtype=float)
    iterations = np.full(medians.shape[0], max_iter, dtype=np.int64)
    if medians.shape[0] == 0:
        return medians, iterations
    if workspace is None or not workspace.fits(*px.shape):
        workspace = Workspace(*px.shape)
    work = _Work(px, py, w, medians, workspace)
    live = np.ones(medians.shape[0], dtype=bool)  # converged sets ride along until
    for k in range(1, max_iter + 1):              # half the working rows are done
        proposal = _step(work, newton)
        step = proposal - work.y
        done = live & (np.hypot(step[:, 0], step[:, 1]) <= tol)
        work.y = proposal
        if done.any():
            medians[work.rows[done]], iterations[work.rows[done]] = proposal[done], k
            live &= ~done
            if not live.any():
                return medians, iterations
            if 2 * np.count_nonzero(live) <= live.size:
                work.keep(live)
                live = np.ones(work.rows.size, dtype=bool)
    medians[work.rows[live]] = work.fallback[live]
    return medians, iterations
