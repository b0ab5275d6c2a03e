"""The compiled Weiszfeld-Vardi-Zhang iteration with safeguarded Newton steps (eqs. 6-7).

One loop over the point sets, scalar code per set (numba ``njit``, float64, ``cache=True`` as in
``swarm.core.kernel``; no Python objects inside): each set is iterated on its own until its step
drops below tol, by the algorithm stated in ``swarm.core.fusion.median``. An evaluation is one pass
over the set's points giving f, s, the pull R, eta and the Hessian sums. It proposes a Newton step
(clipped to a trust radius once one failed), else the Vardi-Zhang step. An evaluation that raised f
undoes its step: after a Newton step the data point the accepted iterate is drawn to is tried once
(a median sitting on a data point), then the Newton step from the accepted iterate is backtracked
by 4x while it is longer than the Vardi-Zhang step, which is taken last (it always descends).

The numpy batch version this replaced is kept as its oracle (tests/weiszfeld_oracle.py); the two
agree to round-off (sums in another order). A set's safeguard state is a float64 vector ``st`` with
the slots below: the current iterate y, the last accepted iterate, its objective, Vardi-Zhang point
and Newton step, the trust radius, how y was proposed and whether the accepted iterate's attracting
data point was tried.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarm.core.kernel_algebra import JIT

COINCIDE = 1e-12  # [m] distance at or below which the iterate sits on a data point
VZ, NEWTON, SNAP = 0.0, 1.0, 2.0  # kind of step that proposed an iterate (slot KIND)
Y, ACC, FALLBACK, DIRECTION = 0, 2, 4, 6  # (x, y) [m] pairs: iterate, accepted, its VZ point, its Newton step
BEST_F, TRUST, KIND, SNAP_TRIED = 8, 9, 10, 11  # f at ACC [m], trust radius [m], kind, 1.0 once snapped
STATE = 12  # slots of the state vector


@njit(**JIT)
def _evaluate(px, py, w, yx, yy):
    """One pass over a set's points px, py (P,) [m] with weights w (P,) at the iterate (yx, yy) [m].

    Returns (f [m], s [1/m], rx, ry, eta, sxx, sxy, syy [1/m]): f = sum_p w_p d_p, s = sum w_p / d_p,
    R = (rx, ry) = sum (w_p / d_p)(x_p - y), eta = the weight with d_p <= COINCIDE (such points count
    as d_p = COINCIDE in f and leave the other sums), S = sum (w_p / d_p^3)(x_p - y)(x_p - y)^T.
    """
    f = s = rx = ry = eta = sxx = sxy = syy = 0.0
    for p in range(px.shape[0]):
        dx, dy = px[p] - yx, py[p] - yy
        d2 = dx * dx + dy * dy
        d = math.sqrt(d2)  # d_p = |x_p - y|
        if d <= COINCIDE:  # Vardi-Zhang: the weight on the iterate leaves the sums
            eta += w[p]
            f += w[p] * COINCIDE
            continue
        inv = w[p] / d  # w_p / d_p (eq. 7)
        f += w[p] * d  # f(y) = sum_p w_p d_p (eq. 6)
        s += inv
        rx += inv * dx  # R = sum_p (w_p / d_p)(x_p - y)
        ry += inv * dy
        q = inv / d2  # w_p / d_p^3
        qdx = q * dx
        sxx += qdx * dx
        sxy += qdx * dy
        syy += q * dy * dy
    return f, s, rx, ry, eta, sxx, sxy, syy


@njit(**JIT)
def _vardi_zhang(yx, yy, s, rx, ry, eta):
    """The Vardi-Zhang point [m]: y' = (1 - gamma) T + gamma y, T - y = R / s, gamma = min(1, eta / |R|)."""
    if eta == 0.0:  # not on a data point: the plain Weiszfeld step (eq. 7)
        return yx + rx / s, yy + ry / s
    r = math.hypot(rx, ry)
    if r <= eta:  # y is the median (Vardi-Zhang optimality condition)
        return yx, yy
    c = (1.0 - min(eta / r, 1.0)) / (s if s > 0.0 else 1.0)  # (1 - gamma) / s
    return yx + c * rx, yy + c * ry


@njit(**JIT)
def _newton(yx, yy, s, rx, ry, eta, sxx, sxy, syy):
    """Newton point y + H^-1 R [m] and whether it is usable, (x, y, ok).

    H = s I - S (the Hessian of eq. 6); usable off the data points with det H > 1e-12 s^2
    (det H <= s^2 / 4 always).
    """
    h11, h22 = s - sxx, s - syy
    det = h11 * h22 - sxy * sxy  # det H
    if not (det > 1e-12 * s * s and eta == 0.0):
        return yx, yy, False
    return yx + (h22 * rx + sxy * ry) / det, yy + (sxy * rx + h11 * ry) / det, True  # y + H^-1 R


@njit(**JIT)
def _clip(yx, yy, nx, ny, trust):
    """The Newton point (nx, ny) pulled back to within ``trust`` [m] of y, (x, y) [m]."""
    sx, sy = nx - yx, ny - yy
    c = min(1.0, trust / max(math.hypot(sx, sy), COINCIDE))
    return yx + sx * c, yy + sy * c


@njit(**JIT)
def _attractor(px, py, w, ax, ay):
    """The data point with the largest w_p / |x_p - a| (the first of ties), (x, y) [m]."""
    best, k = -1.0, 0
    for p in range(px.shape[0]):
        v = w[p] / max(math.hypot(px[p] - ax, py[p] - ay), COINCIDE)
        if v > best:
            best, k = v, p
    return px[k], py[k]


@njit(**JIT)
def _accept(st, f, vx, vy, nx, ny, ok):
    """Make the current iterate st[Y] the accepted one (in place): its objective f [m], its
    Vardi-Zhang point (vx, vy) and, if ok, its Newton step to (nx, ny) [m]. An accepted Newton
    step grows a finite trust radius to twice its length."""
    if st[KIND] == NEWTON and st[TRUST] < np.inf:
        st[TRUST] = max(st[TRUST], 2.0 * math.hypot(st[Y] - st[ACC], st[Y + 1] - st[ACC + 1]))
    st[BEST_F], st[ACC], st[ACC + 1] = f, st[Y], st[Y + 1]
    st[FALLBACK], st[FALLBACK + 1] = vx, vy
    st[DIRECTION], st[DIRECTION + 1] = (nx - st[Y], ny - st[Y + 1]) if ok else (0.0, 0.0)
    st[SNAP_TRIED] = 0.0


@njit(**JIT)
def _undo(px, py, w, st):
    """The next iterate (x, y) [m] after the current one raised f (state st updated in place):
    the accepted iterate's attracting data point once, else its Newton step backtracked 4x
    (which sets the trust radius) while longer than its Vardi-Zhang step, else that step."""
    ax, ay, ux, uy, was = st[ACC], st[ACC + 1], st[DIRECTION], st[DIRECTION + 1], st[KIND]
    failed = math.hypot(st[Y] - ax, st[Y + 1] - ay)
    dir_len = math.hypot(ux, uy)
    vz_len = math.hypot(st[FALLBACK] - ax, st[FALLBACK + 1] - ay)
    shrink = (dir_len if was == SNAP else failed) / 4.0  # backtrack the Newton step 4x
    if was != VZ:
        st[TRUST] = shrink
    if was == NEWTON and st[SNAP_TRIED] == 0.0:
        tx, ty = _attractor(px, py, w, ax, ay)
        if math.hypot(tx - ax, ty - ay) < failed:
            st[KIND], st[SNAP_TRIED] = SNAP, 1.0
            return tx, ty
    if was != VZ and shrink > vz_len and dir_len > 0.0:
        st[KIND] = NEWTON
        c = shrink / dir_len
        return ax + ux * c, ay + uy * c
    st[KIND] = VZ
    return st[FALLBACK], st[FALLBACK + 1]


@njit(**JIT)
def _step(px, py, w, st, newton):
    """Evaluate the iterate st[Y] of one set, update its safeguard state st, return the next (x, y) [m]."""
    yx, yy = st[Y], st[Y + 1]
    f, s, rx, ry, eta, sxx, sxy, syy = _evaluate(px, py, w, yx, yy)
    vx, vy = _vardi_zhang(yx, yy, s, rx, ry, eta)
    nx, ny, ok = yx, yy, False
    if newton:
        nx, ny, ok = _newton(yx, yy, s, rx, ry, eta, sxx, sxy, syy)
        if ok and st[TRUST] < np.inf:
            nx, ny = _clip(yx, yy, nx, ny, st[TRUST])
    if f > st[BEST_F] * (1.0 + 1e-12):  # f went up (above rounding noise): undo the step
        return _undo(px, py, w, st)
    _accept(st, f, vx, vy, nx, ny, ok)
    st[KIND] = NEWTON if ok else VZ
    return (nx, ny) if ok else (vx, vy)


@njit(**JIT)
def _median(px, py, w, y0x, y0y, tol, max_iter, newton, st):
    """Iterate one set (px, py, w (P,)) from (y0x, y0y) [m] with the state vector st (STATE,).

    Returns (x, y [m], evaluations): the first iterate reached by a step <= tol [m], else after
    max_iter evaluations the Vardi-Zhang point of the last accepted iterate.
    """
    st[Y], st[Y + 1], st[ACC], st[ACC + 1], st[FALLBACK], st[FALLBACK + 1] = y0x, y0y, y0x, y0y, y0x, y0y
    st[DIRECTION], st[DIRECTION + 1], st[KIND], st[SNAP_TRIED] = 0.0, 0.0, VZ, 0.0
    st[BEST_F], st[TRUST] = np.inf, np.inf
    for k in range(1, max_iter + 1):
        nx, ny = _step(px, py, w, st, newton)
        moved = math.hypot(nx - st[Y], ny - st[Y + 1])
        st[Y], st[Y + 1] = nx, ny
        if moved <= tol:  # the set's result, recorded when its step drops below tol
            return nx, ny, k
    return st[FALLBACK], st[FALLBACK + 1], max_iter


@njit(**JIT)
def weiszfeld_sets(px, py, w, start, tol, max_iter, newton):
    """The iteration over B point sets, one after another (eqs. 6-7).

    px, py : (B, P) float64 C-contiguous coordinates [m]; w : (B, P) weights >= 0 (zeros =
    padding, each row a positive total); start : (B, 2) [m]; tol [m]; max_iter : int; newton :
    bool. Inputs are not modified. Returns (medians (B, 2) [m], iterations (B,) int64).
    """
    n = start.shape[0]
    medians, iterations, st = np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty(STATE)
    for b in range(n):
        x, y, k = _median(px[b], py[b], w[b], start[b, 0], start[b, 1], tol, max_iter, newton, st)
        medians[b, 0], medians[b, 1], iterations[b] = x, y, k
    return medians, iterations
