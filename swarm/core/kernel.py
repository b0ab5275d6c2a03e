"""The compiled FastSLAM 2.0 core: predict and one observation epoch as numba kernels.

One loop over particles does what Bailey's ``fastslam2_sim.m`` does per particle; the arrays
are the ``ParticleSet``'s (N particles, M landmark slots) and every kernel returns new arrays
(the inputs are never written, so a checkpoint holding the old ones stays valid).  Randomness
comes only from the injected draws (``particles.EpochDraws``), so a run is deterministic and
equals the per-particle oracle (tests/reference_fastslam2.py) up to round-off.  Compiled lazily
on first call with ``cache=True`` (see ``kernel_algebra``); the algebra lives there.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarm.core.kernel_algebra import (EPS, JIT, chol3, feature_update, linearise, log_gauss3, log_likelihood,
                                       pose_update, stratified_indices, wrap)


@njit(**JIT)
def _propagate(P, a0, a1, gu, Q, out):
    """out = Gv P Gv^T + Gu Q Gu^T for Gv = I + A e_phi^T, A = (a0, a1, 0); P, out (3, 3), gu (3, 2).

    Gv P Gv^T = P + A p^T + p A^T + P_phiphi A A^T with p = P[:, 2] (Bailey's predict.m)."""
    A = (a0, a1, 0.0)
    for r in range(3):
        for s in range(3):
            v = P[r, s] + A[r] * P[s, 2] + P[r, 2] * A[s] + P[2, 2] * A[r] * A[s]
            for j in range(2):
                for k in range(2):
                    v += Q[j, k] * gu[r, j] * gu[s, k]
            out[r, s] = v


@njit(**JIT)
def predict_bicycle(pose, pose_cov, v, g, dt, wheelbase, Q):
    """Bailey's vehicle (paper eq. 1) for poses (N, 3) and covariances (N, 3, 3); control
    (v [m/s], g [rad] steer), dt [s], wheelbase [m], Q (2, 2).  Returns (pose, pose_cov) new.

    x += v dt cos(g + phi); y += v dt sin(g + phi); phi += v dt sin(g) / WB;
    Pv = Gv Pv Gv^T + Gu Q Gu^T (predict.m, no sampling: FastSLAM 2.0 samples the proposal)."""
    n = pose.shape[0]
    out, cov, gu = np.empty_like(pose), np.empty((n, 3, 3)), np.empty((3, 2))
    gu[2, 0], gu[2, 1] = dt * math.sin(g) / wheelbase, v * dt * math.cos(g) / wheelbase
    for i in range(n):
        s, c = math.sin(g + pose[i, 2]), math.cos(g + pose[i, 2])
        gu[0, 0], gu[0, 1], gu[1, 0], gu[1, 1] = dt * c, -v * dt * s, dt * s, v * dt * c  # Gu = d move / d u
        _propagate(pose_cov[i], -v * dt * s, v * dt * c, gu, Q, cov[i])
        out[i, 0] = pose[i, 0] + v * dt * c
        out[i, 1] = pose[i, 1] + v * dt * s
        out[i, 2] = wrap(pose[i, 2] + v * dt * math.sin(g) / wheelbase)
    return out, cov


@njit(**JIT)
def predict_unicycle(pose, pose_cov, v, w, dt, Q):
    """Unicycle (``motion.UnicycleModel``, forward Euler): control (v [m/s], w [rad/s]), dt [s];
    poses (N, 3), covariances (N, 3, 3), Q (2, 2).  Returns (pose, pose_cov) new.

    x += v dt cos(phi); y += v dt sin(phi); phi += w dt;  Pv = Gv Pv Gv^T + Gu Q Gu^T."""
    n = pose.shape[0]
    out, cov, gu = np.empty_like(pose), np.empty((n, 3, 3)), np.zeros((3, 2))
    gu[2, 1] = dt
    for i in range(n):
        s, c = math.sin(pose[i, 2]), math.cos(pose[i, 2])
        gu[0, 0], gu[1, 0] = dt * c, dt * s
        _propagate(pose_cov[i], -v * dt * s, v * dt * c, gu, Q, cov[i])
        out[i, 0] = pose[i, 0] + v * dt * c
        out[i, 1] = pose[i, 1] + v * dt * s
        out[i, 2] = wrap(pose[i, 2] + w * dt)
    return out, cov


@njit(**JIT)
def pose_mean(w, pose):
    """Weighted mean pose (3,) of poses (N, 3) with weights w (N,) summing to 1: x = sum w x_i,
    y = sum w y_i, heading = atan2(sum w sin phi_i, sum w cos phi_i) (circular mean)."""
    x = y = s = c = 0.0
    for i in range(pose.shape[0]):
        x += w[i] * pose[i, 0]
        y += w[i] * pose[i, 1]
        s += w[i] * math.sin(pose[i, 2])
        c += w[i] * math.cos(pose[i, 2])
    out = np.empty(3)
    out[0], out[1], out[2] = x, y, math.atan2(s, c)
    return out


@njit(**JIT)
def position_cov(w, pose, xy):
    """(2, 2) weighted covariance sum_i w_i d_i d_i^T [m^2] of the positions of poses (N, 3) about
    xy (2,), d_i = pose_i[:2] - xy; w (N,) summing to 1 (robot sightings' tracks)."""
    a = b = c = 0.0
    for i in range(pose.shape[0]):
        dx, dy = pose[i, 0] - xy[0], pose[i, 1] - xy[1]
        a += w[i] * dx * dx
        b += w[i] * dx * dy
        c += w[i] * dy * dy
    out = np.empty((2, 2))
    out[0, 0], out[0, 1], out[1, 0], out[1, 1] = a, b, b, c
    return out


@njit(**JIT)
def _sample(xv, L, n, out):
    """out = xv + L n (3,) with the heading wrapped (multivariate_gauss.m); L Cholesky components."""
    l00, l10, l20, l11, l21, l22 = L
    out[0] = xv[0] + l00 * n[0]
    out[1] = xv[1] + l10 * n[0] + l11 * n[1]
    out[2] = wrap(xv[2] + l20 * n[0] + l21 * n[1] + l22 * n[2])


@njit(**JIT)
def _propose_and_weigh(pose, pose_cov, lm_mean, lm_cov, z, ids, R, known, normals, xs, upd_mean, upd_cov):
    """Per particle i: the sequential proposal over the mapped observations, the sampled pose
    xs[i], the EKF-updated landmarks upd_mean[i, k], upd_cov[i, k] (k mapped) and the log weight
    factor log p(z | xs) + log p(xs | x_{k-1}) - log q(xs) (sample_proposal.m), returned (N,)."""
    n, kk = pose.shape[0], ids.shape[0]
    dlogw, xv, Pv = np.empty(n), np.empty(3), np.empty((3, 3))
    for i in range(n):
        for r in range(3):
            xv[r] = pose[i, r]
            for s in range(3):
                Pv[r, s] = pose_cov[i, r, s]
        for k in range(kk):  # refine the proposal one feature after another, Jacobians at the refined mean
            if known[k]:
                j = ids[k]
                zr, zb, a, b, c, e, s00, s01, s11 = linearise(xv[0], xv[1], xv[2], lm_mean[i, j, 0],
                                                              lm_mean[i, j, 1], lm_cov[i, j], R[k])
                pose_update(xv, Pv, a, b, c, e, s00, s01, s11, z[k, 0] - zr, wrap(z[k, 1] - zb))
        xv[2] = wrap(xv[2])
        for r in range(3):
            for s in range(r + 1, 3):
                Pv[r, s] = Pv[s, r] = 0.5 * (Pv[r, s] + Pv[s, r])
        L = chol3(Pv)
        _sample(xv, L, normals[i], xs[i])  # xs ~ N(xv, Pv)
        loglik = 0.0
        for k in range(kk):  # likelihood_given_xv.m and feature_update.m at the sampled pose
            if known[k]:
                j = ids[k]
                zr, zb, a, b, c, e, s00, s01, s11 = linearise(xs[i, 0], xs[i, 1], xs[i, 2], lm_mean[i, j, 0],
                                                              lm_mean[i, j, 1], lm_cov[i, j], R[k])
                nu_r, nu_b = z[k, 0] - zr, wrap(z[k, 1] - zb)
                loglik += log_likelihood(nu_r, nu_b, s00, s01, s11)
                feature_update(lm_mean[i, j], lm_cov[i, j], a, b, c, e, s00, s01, s11, nu_r, nu_b,
                               upd_mean[i, k], upd_cov[i, k])
        x0 = pose[i]
        log_prior = log_gauss3(xs[i, 0] - x0[0], xs[i, 1] - x0[1], wrap(xs[i, 2] - x0[2]), chol3(pose_cov[i]))
        log_prop = log_gauss3(xs[i, 0] - xv[0], xs[i, 1] - xv[1], wrap(xs[i, 2] - xv[2]), L)
        dlogw[i] = loglik + log_prior - log_prop  # w <- w p(z | xs) p(xs | x_{k-1}) / q(xs)
    return dlogw


@njit(**JIT)
def _normalise(logw, dlogw, out):
    """out = logw + dlogw - logsumexp(logw + dlogw) (N,): normalised log weights."""
    top = -np.inf
    for i in range(logw.shape[0]):
        out[i] = logw[i] + dlogw[i]
        top = max(top, out[i])
    total = 0.0
    for i in range(logw.shape[0]):
        total += math.exp(out[i] - top)
    shift = top + math.log(total)
    for i in range(logw.shape[0]):
        out[i] -= shift


@njit(**JIT)
def _weights(logw):
    """Normalised weights w (N,) of log weights (N,) and Neff = 1 / sum w^2."""
    n, top = logw.shape[0], -np.inf
    for i in range(n):
        top = max(top, logw[i])
    w, total = np.empty(n), 0.0
    for i in range(n):
        w[i] = math.exp(logw[i] - top)
        total += w[i]
    sq = 0.0
    for i in range(n):
        w[i] /= total
        sq += w[i] * w[i]
    return w, 1.0 / sq


@njit(**JIT)
def epoch(pose, pose_cov, logw, lm_mean, lm_cov, z, ids, R, known, normals, uniforms, neff_ratio):
    """One observation epoch of FastSLAM 2.0 (Bailey's fastslam2_sim.m main loop, after predict).

    pose (N, 3), pose_cov (N, 3, 3), logw (N,), lm_mean (N, M, 2), lm_cov (N, M, 2, 2): the
    particle set (room for every id); z (K, 2) range [m] / bearing [rad]; ids (K,) unique int64
    ids < M; R (K, 2, 2) sensor noise; known (K,) mapped before this epoch; normals (N, 3),
    uniforms (N,) the epoch's draws.  Mapped observations: proposal, sample, reweight, EKF
    update, stratified resampling when Neff < neff_ratio N.  New ones: the pose is sampled from
    the accumulated proposal if nothing was mapped, then the features are initialised.
    Returns (pose, pose_cov, logw, lm_mean, lm_cov, neff before resampling, resampled, keep), new arrays;
    keep (N,) int64: particle i descends from particle keep[i] (arange(N) without resampling).
    """
    n, kk = pose.shape[0], ids.shape[0]
    for k in range(kk):
        for k2 in range(k):
            if ids[k] == ids[k2]:
                raise ValueError("observed landmark ids must be unique within an epoch")
    xs, upd_mean, upd_cov = np.empty((n, 3)), np.empty((n, kk, 2)), np.empty((n, kk, 2, 2))
    out_logw, keep, neff, resampled = np.empty(n), np.arange(n), float(n), False
    mapped = False
    for k in range(kk):
        mapped = mapped or known[k]
    if mapped:
        dlogw = _propose_and_weigh(pose, pose_cov, lm_mean, lm_cov, z, ids, R, known, normals, xs, upd_mean, upd_cov)
        _normalise(logw, dlogw, out_logw)
        w, neff = _weights(out_logw)
        if neff < neff_ratio * n:
            keep, resampled = stratified_indices(w, uniforms), True
            for i in range(n):
                out_logw[i] = -math.log(n)
    else:
        for i in range(n):
            out_logw[i] = logw[i]
        for i in range(n):
            _sample(pose[i], chol3(pose_cov[i]), normals[i], xs[i])
    out_pose, out_cov = np.empty((n, 3)), np.zeros((n, 3, 3))
    out_mean, out_lm_cov = np.empty_like(lm_mean), np.empty_like(lm_cov)
    for i in range(n):
        src = keep[i]  # resampled particles are copies, sharing no memory
        for r in range(3):
            out_pose[i, r] = xs[src, r]
            out_cov[i, r, r] = EPS  # Pv = EPS I after sampling
        for j in range(lm_mean.shape[1]):
            for r in range(2):
                out_mean[i, j, r] = lm_mean[src, j, r]
                for s in range(2):
                    out_lm_cov[i, j, r, s] = lm_cov[src, j, r, s]
        x, y, phi = out_pose[i, 0], out_pose[i, 1], out_pose[i, 2]
        for k in range(kk):
            j = ids[k]
            if known[k]:
                for r in range(2):
                    out_mean[i, j, r] = upd_mean[src, k, r]
                    for s in range(2):
                        out_lm_cov[i, j, r, s] = upd_cov[src, k, r, s]
                continue
            r, s, c = z[k, 0], math.sin(z[k, 1] + phi), math.cos(z[k, 1] + phi)  # add_feature.m
            out_mean[i, j, 0], out_mean[i, j, 1] = x + r * c, y + r * s  # xf = x + r (cos, sin)(b + phi)
            g00, g01, g10, g11 = c, -r * s, s, r * c  # Gz = d xf / d z
            Rk = R[k]
            m00, m01 = g00 * Rk[0, 0] + g01 * Rk[1, 0], g00 * Rk[0, 1] + g01 * Rk[1, 1]  # Gz R
            m10, m11 = g10 * Rk[0, 0] + g11 * Rk[1, 0], g10 * Rk[0, 1] + g11 * Rk[1, 1]
            out_lm_cov[i, j, 0, 0] = m00 * g00 + m01 * g01  # Pf = Gz R Gz^T (eq. 5)
            out_lm_cov[i, j, 0, 1] = m00 * g10 + m01 * g11
            out_lm_cov[i, j, 1, 0] = m10 * g00 + m11 * g01
            out_lm_cov[i, j, 1, 1] = m10 * g10 + m11 * g11
    return out_pose, out_cov, out_logw, out_mean, out_lm_cov, neff, resampled, keep
