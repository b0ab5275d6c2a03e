"""The numpy batch Weiszfeld-Vardi-Zhang iteration, the oracle of the compiled kernel.

The library's code before issue 16 (fusion/weiszfeld.py and workspace.py), unchanged: it
judges ``swarm.core.fusion.kernel_median`` as tests/reference_fastslam2.py judges the
compiled filter. Vectorised over sets (a set's result is recorded when its step drops
below tol; converged sets ride along until half are done, then the rest are compacted).
The algorithm (paper eqs. 6-7): ``swarm.core.fusion.median``.
"""
from __future__ import annotations

import numpy as np

VZ, NEWTON, SNAP = 0, 1, 2  # kind of step that proposed an iterate
COINCIDE = 1e-12  # [m] distance at or below which the iterate sits on a data point


class Workspace:
    """Float64 buffers for ``weiszfeld``, up to ``sets`` point sets of ``points``: planes, two (3, sets,
    points) copies of (px, py, w) ping-ponged on compaction; scratch (6, sets, points); ones (points,)."""

    def __init__(self, sets: int, points: int):
        self.planes = np.empty((2, 3, sets, points))
        self.scratch = np.empty((6, sets, points))
        self.ones = np.ones(points)

    def fits(self, sets: int, points: int) -> bool:
        """Whether B = sets point sets of P = points points fit."""
        return self.planes.shape[2] >= sets and self.planes.shape[3] == points


class WorkingSets:
    """The point sets still iterating: their planes, iterates and safeguard state.

    rows (m,) original set indices; px, py, w (m, P) planes; y (m, 2) current iterates [m]; kind (m,)
    how y was proposed. Safeguard, all about the last accepted iterate ``accepted`` (m, 2): its objective
    best_f (m,), its Vardi-Zhang point ``fallback`` (m, 2), its Newton step ``direction`` (m, 2) (0 if
    none), whether its attracting data point was tried (snap_tried, (m,)), and the Newton trust radius
    ``trust`` (m,) [m] (inf until a Newton step fails; ``trusting`` once any is finite).
    """

    STATE = ("rows", "y", "kind", "best_f", "accepted", "fallback", "direction",
             "snap_tried", "trust")

    def __init__(self, px, py, w, y: np.ndarray, ws: Workspace):
        n = y.shape[0]
        self.ws, self.side = ws, 0
        ws.planes[0, 0, :n], ws.planes[0, 1, :n], ws.planes[0, 2, :n] = px, py, w
        self.px, self.py, self.w = ws.planes[0, :, :n]
        self.scratch, self.ones = list(ws.scratch[:, :n]), ws.ones
        self.rows, self.y, self.kind = np.arange(n), y.copy(), np.full(n, VZ)
        self.best_f, self.trust = np.full(n, np.inf), np.full(n, np.inf)
        self.accepted, self.fallback, self.direction = y.copy(), y.copy(), np.zeros_like(y)
        self.snap_tried = np.zeros(n, dtype=bool)
        self.trusting = False  # whether any trust radius is finite (skips the clipping)

    def keep(self, mask: np.ndarray) -> None:
        """Drop the sets where mask (m,) is False (planes copied to the other buffer)."""
        idx = np.flatnonzero(mask)
        self.side = 1 - self.side
        dest = self.ws.planes[self.side, :, : idx.size]
        for plane, out in zip((self.px, self.py, self.w), dest):
            np.take(plane, idx, axis=0, out=out)
        self.px, self.py, self.w = dest
        for name in self.STATE:
            setattr(self, name, getattr(self, name)[idx])
        self.scratch = [b[: idx.size] for b in self.scratch]

    def accept(self, idx, f, y_vz, proposal, newton_ok) -> None:
        """Make the current iterates of ``idx`` (index array, or None for all) accepted: f (m,) their
        objective, y_vz (m, 2) their Vardi-Zhang points, proposal (m, 2) the next iterates, newton_ok (m,)
        where the proposal is a Newton step."""
        if idx is None:  # all accepted: rebind instead of copying (the common case)
            self._grow_trust(slice(None))
            self.best_f, self.accepted, self.fallback = f, self.y, y_vz
            self.direction = np.where(newton_ok[:, None], proposal - self.y, 0.0)
            if self.snap_tried.any():
                self.snap_tried = np.zeros_like(self.snap_tried)
            return
        self._grow_trust(idx)
        self.best_f[idx], self.accepted[idx] = f[idx], self.y[idx]
        self.fallback[idx] = y_vz[idx]
        self.direction[idx] = np.where(newton_ok[idx, None], proposal[idx] - self.y[idx], 0.0)
        self.snap_tried[idx] = False

    def _grow_trust(self, idx) -> None:
        """Double the trust radius to twice an accepted Newton step's length."""
        if self.trusting:
            moved = np.hypot(*(self.y[idx] - self.accepted[idx]).T)
            grown = np.maximum(self.trust[idx], 2.0 * moved)
            self.trust[idx] = np.where(self.kind[idx] == NEWTON, grown, self.trust[idx])


# Dot products over the last axis, (..., P) x (..., P) -> (...).
rowdot = getattr(np, "vecdot", None) or (lambda a, b: np.einsum("...p,...p->...", a, b))


def _evaluate(work: WorkingSets):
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
    pull[:, 0], pull[:, 1] = rowdot(inv, dx), rowdot(inv, dy)
    return rowdot(work.w, d), inv @ work.ones, pull, eta, (dx, dy, d2, inv)


def _vardi_zhang(y: np.ndarray, s: np.ndarray, pull: np.ndarray, eta) -> np.ndarray:
    """y' = (1 - gamma) T + gamma y, T - y = R / s, gamma = min(1, eta / r), (m, 2) [m]."""
    if eta is None:  # no iterate on a data point: the plain Weiszfeld step (eq. 7)
        return y + pull / s[:, None]
    r = np.hypot(pull[:, 0], pull[:, 1])
    moves = r > eta  # otherwise y is the median (Vardi-Zhang optimality condition)
    gamma = np.minimum(eta / np.where(moves, r, 1.0), 1.0)
    return y + np.where(moves, (1.0 - gamma) / np.where(s > 0, s, 1.0), 0.0)[:, None] * pull


def _newton(work: WorkingSets, s, pull, eta, planes) -> tuple[np.ndarray, np.ndarray]:
    """Newton point y + H^-1 R (m, 2) [m] and where it is usable (m,) bool.

    H = s I - sum_p (w_p / d_p^3) (x_p - y)(x_p - y)^T (the Hessian of eq. 6); usable
    off the data points with det H > 1e-12 s^2 (det H <= s^2 / 4 always).
    """
    dx, dy, d2, inv = planes
    q, qdx = work.scratch[2], work.scratch[5]  # q overwrites d (no longer needed)
    np.divide(inv, d2, out=q)  # w_p / d_p^3
    np.multiply(q, dx, out=qdx)
    sxx, sxy = rowdot(qdx, dx), rowdot(qdx, dy)
    syy = rowdot(np.multiply(q, dy, out=q), dy)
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


def _undo(work: WorkingSets, uphill: np.ndarray, proposal: np.ndarray, kind: np.ndarray) -> None:
    """Replace the proposals of the sets whose current iterate raised f (in place):
    snap to the attracting data point once, else backtrack the Newton step 4x (and set
    the trust radius to it) while longer than the Vardi-Zhang step, else take that."""
    rows = np.flatnonzero(uphill)
    acc, dirn, was = work.accepted[rows], work.direction[rows], work.kind[rows]
    failed, dir_len = np.hypot(*(work.y[rows] - acc).T), np.hypot(*dirn.T)
    vz_len = np.hypot(*(work.fallback[rows] - acc).T)
    attractor = _attractor(work.px[rows], work.py[rows], work.w[rows], acc)
    snap = (was == NEWTON) & ~work.snap_tried[rows] & (np.hypot(*(attractor - acc).T) < failed)
    shrink = np.where(was == SNAP, dir_len, failed) / 4.0  # backtrack the Newton step
    back = (was != VZ) & ~snap & (shrink > vz_len) & (dir_len > 0.0)
    work.trust[rows] = np.where(was != VZ, shrink, work.trust[rows])
    work.trusting = True
    target = acc + dirn * (shrink / np.where(dir_len > 0.0, dir_len, 1.0))[:, None]
    proposal[rows] = np.where(snap[:, None], attractor,
                              np.where(back[:, None], target, work.fallback[rows]))
    kind[rows] = np.where(snap, SNAP, np.where(back, NEWTON, VZ))
    work.snap_tried[rows] |= snap


def _clip(y: np.ndarray, y_newton: np.ndarray, trust: np.ndarray) -> np.ndarray:
    """Newton points pulled back to within the trust radius (m,) [m] of y, (m, 2)."""
    step = y_newton - y
    length = np.maximum(np.hypot(step[:, 0], step[:, 1]), COINCIDE)
    return y + step * np.minimum(1.0, trust / length)[:, None]


def _step(work: WorkingSets, newton: bool) -> np.ndarray:
    """Evaluate the current iterates, update the safeguard, return the next (m, 2) [m]."""
    f, s, pull, eta, planes = _evaluate(work)
    y_vz = _vardi_zhang(work.y, s, pull, eta)
    if newton:
        y_newton, ok = _newton(work, s, pull, eta, planes)
        if work.trusting:
            y_newton = _clip(work.y, y_newton, work.trust)
        proposal = y_newton if ok.all() else np.where(ok[:, None], y_newton, y_vz)
    else:
        proposal, ok = y_vz.copy(), np.zeros(f.shape[0], dtype=bool)
    kind = np.where(ok, NEWTON, VZ)
    uphill = f > work.best_f * (1.0 + 1e-12)  # above rounding noise
    if uphill.any():
        work.accept(np.flatnonzero(~uphill), f, y_vz, proposal, ok)
        _undo(work, uphill, proposal, kind)
    else:
        work.accept(None, f, y_vz, proposal, ok)
    work.kind = kind
    return proposal


def weiszfeld(px: np.ndarray, py: np.ndarray, w: np.ndarray, start: np.ndarray,
              tol: float, max_iter: int, newton: bool = True,
              workspace: Workspace | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched Weiszfeld-Vardi-Zhang iteration on prepared arrays (eqs. 6-7).

    px, py : (B, P) float64 coordinates [m], best centred near the medians; w : (B, P) float64 weights
    >= 0 (zeros = padding); start : (B, 2) [m]; tol [m] : a set stops (and no longer changes) once its
    step is shorter; max_iter : cap (a set still moving then returns the Vardi-Zhang point of its best
    evaluated iterate); newton : propose safeguarded Newton steps; workspace : buffers to reuse
    (default: fresh ones). Inputs are copied, never modified.
    Returns (medians (B, 2) [m], iterations (B,) int64: evaluations per set).
    """
    medians = np.array(start, dtype=float)
    iterations = np.full(medians.shape[0], max_iter, dtype=np.int64)
    if medians.shape[0] == 0:
        return medians, iterations
    if workspace is None or not workspace.fits(*px.shape):
        workspace = Workspace(*px.shape)
    work = WorkingSets(px, py, w, medians, workspace)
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
