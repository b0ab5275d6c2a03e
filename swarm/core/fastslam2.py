"""FastSLAM 2.0 on landmarks (Bailey's ``fastslam2_sim.m``): the filter's functional interface.

State is a struct of arrays (``ParticleSet``); each step is a function from arrays to new
arrays. Particles: N; landmark slots: M (grown on demand, indexed by id). Known data
association. Log-weights throughout. Randomness comes only from the pre-drawn ``EpochDraws``
so the compiled epoch can be checked against a per-particle loop. ``predict`` and ``observe``
run the compiled kernels of ``swarm.core.kernel``; the gate and the summaries (``gate``,
``bearing_sd``) stay numpy, vectorised over particles.
"""
from __future__ import annotations

import numpy as np

from swarm.core import rangebearing as rb
from swarm.core.geometry import wrap_angle
from swarm.core.motion import BicycleModel, MotionModel, UnicycleModel, propagate_covariance
from swarm.core.particles import EpochDraws, ParticleSet, ensure_capacity


def predict(ps: ParticleSet, u: np.ndarray, dt: float, motion: MotionModel, Q: np.ndarray) -> ParticleSet:
    """Move every particle with the shared noisy control u (2,) over dt [s] and grow its pose covariance.

    Pv = Gv Pv Gv^T + Gu Q Gu^T (Bailey's predict.m, no sampling: FastSLAM 2.0 samples
    from the proposal instead).  Q : (2, 2) control noise covariance.  The bicycle and the
    unicycle run compiled (``kernel.predict_bicycle`` / ``predict_unicycle``, the equations of
    ``swarm.core.motion``); any other ``MotionModel`` through its own ``move`` / ``linearise``.
    """
    from swarm.core import kernel  # noqa: PLC0415  lazy: numba ~0.4 s loads with the first step, not at start-up

    Q = np.ascontiguousarray(Q, dtype=float)
    if type(motion) is BicycleModel:
        pose, cov = kernel.predict_bicycle(ps.pose, ps.pose_cov, float(u[0]), float(u[1]), float(dt),
                                           float(motion.wheelbase), Q)
    elif type(motion) is UnicycleModel:
        pose, cov = kernel.predict_unicycle(ps.pose, ps.pose_cov, float(u[0]), float(u[1]), float(dt), Q)
    else:
        a, gu = motion.linearise(ps.pose, u, dt)
        pose, cov = motion.move(ps.pose, u, dt), propagate_covariance(ps.pose_cov, a, gu, Q)
    return ParticleSet(pose, cov, ps.logw, ps.lm_mean, ps.lm_cov, ps.seen, ps.first_seen, ps.held)


def observation_model(pose: np.ndarray, lm: np.ndarray, lm_cov: np.ndarray, R: np.ndarray):
    """Predicted range-bearing and Jacobians (Bailey's compute_jacobians.m), batched.

    pose : (..., 3); lm : (..., 2); lm_cov : (..., 2, 2); R : (2, 2).
    Returns zp (..., 2), Hv (..., 2, 3), Hf (..., 2, 2), S (..., 2, 2) = Hf Pf Hf^T + R.
    """
    dx = lm[..., 0] - pose[..., 0]
    dy = lm[..., 1] - pose[..., 1]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    zp = np.stack([d, wrap_angle(np.arctan2(dy, dx) - pose[..., 2])], axis=-1)  # eq. 4
    hf = np.empty(dx.shape + (2, 2))
    hf[..., 0, 0], hf[..., 0, 1] = dx / d, dy / d
    hf[..., 1, 0], hf[..., 1, 1] = -dy / d2, dx / d2
    hv = np.zeros(dx.shape + (2, 3))
    hv[..., :, :2] = -hf
    hv[..., 1, 2] = -1.0
    S = hf @ lm_cov @ np.swapaxes(hf, -1, -2) + R
    return zp, hv, hf, S


def gate(ps: ParticleSet, z: np.ndarray, ids: np.ndarray, R: np.ndarray, chi2: float) -> np.ndarray:
    """Mask (K,) of the observations z (K, 2) of mapped landmarks ``ids`` (K,) that pass a
    chi-square gate; R : (K, 2, 2).

    Per particle, d2 = nu^T (Hv Pv Hv^T + Hf Pf Hf^T + R)^-1 nu: the innovation at the pose before
    sampling, against its predictive covariance (pose, landmark and sensor noise).  An observation
    passes when particles of total weight >= 1/2 have d2 <= chi2 (the weighted median of d2 is
    inside the gate), so every particle uses the same observations and the weights stay comparable.
    """
    lin = rb.linearise(ps.pose[:, None, :], ps.lm_mean[:, ids], ps.lm_cov[:, ids], R)
    nu_r, nu_b = rb.innovation(z[None, :, :], lin)
    d2 = rb.mahalanobis2(nu_r, nu_b, *rb.predictive_cov(lin, ps.pose_cov[:, None]))  # (N, K)
    return ps.weights() @ (d2 <= chi2) >= 0.5


def bearing_sd(ps: ParticleSet) -> float:
    """How well the robot knows where its map is [rad]: the median over mapped landmarks j of
    sqrt(sum_i w_i (wrap(b_ij - b_j)^2 + h_ij Pv_i h_ij^T)), the spread over particles i of the
    bearing b_ij each predicts to its own estimate of j (about their circular mean b_j), plus the
    bearing variance of the pose covariance accumulated since the last sample (h_ij = d b / d pose).
    0 with no landmark mapped.  A shared offset of pose and map (the start's heading error) does
    not count; a pose that drifted from its map (a long gap) or a pose hypothesis that only one
    landmark constrains does."""
    ids = np.flatnonzero(ps.seen)
    if ids.size == 0:
        return 0.0
    w = ps.weights()
    dx = ps.lm_mean[:, ids, 0] - ps.pose[:, 0:1]  # (N, L)
    dy = ps.lm_mean[:, ids, 1] - ps.pose[:, 1:2]
    d2 = dx * dx + dy * dy
    b = np.arctan2(dy, dx) - ps.pose[:, 2:3]
    mean_b = np.arctan2(w @ np.sin(b), w @ np.cos(b))
    spread = w @ wrap_angle(b - mean_b) ** 2  # (L,)
    h = np.stack([dy / d2, -dx / d2, -np.ones_like(dx)], axis=-1)  # d b / d (x, y, phi)  (N, L, 3)
    pv = w @ np.einsum("nli,nij,nlj->nl", h, ps.pose_cov, h)  # h Pv h^T
    return float(np.median(np.sqrt(spread + pv)))


def observe(ps: ParticleSet, z: np.ndarray, ids: np.ndarray, step: int, R: np.ndarray,
            neff_ratio: float, draws: EpochDraws, stats: dict | None = None) -> ParticleSet:
    """One observation epoch of FastSLAM 2.0 (Bailey's fastslam2_sim.m main loop), compiled.

    z : (K, 2) range [m] / bearing [rad]; ids : (K,) unique landmark ids (``FastSLAM2.step``
    drops duplicates; here they raise ValueError); R : (2, 2) sensor noise, or (K, 2, 2) one
    per observation; step : the step number stored as first-observation time of new
    landmarks.  Mapped landmarks: proposal, sample, reweight, EKF update, stratified
    resampling when Neff < neff_ratio * N.  Then new landmarks (after sampling the pose from
    the accumulated proposal if nothing was mapped).  ``kernel.epoch`` does it all.
    stats (optional dict): counts "mapped", "new", "resampled" epochs; "neff" the last Neff
    before resampling (N when nothing was mapped).
    """
    if len(ids) == 0:
        return ps
    from swarm.core import kernel  # noqa: PLC0415  lazy: numba, see ``predict``

    ids = np.ascontiguousarray(ids, dtype=np.int64)
    ps = ensure_capacity(ps, int(ids.max()) + 1)
    R = np.asarray(R, dtype=float)
    R = np.ascontiguousarray(np.tile(R, (len(ids), 1, 1)) if R.ndim == 2 else R)  # (K, 2, 2)
    known = ps.seen[ids]
    pose, cov, logw, lm_mean, lm_cov, n_eff, resampled, keep = kernel.epoch(
        ps.pose, ps.pose_cov, ps.logw, ps.lm_mean, ps.lm_cov, np.ascontiguousarray(z, dtype=float), ids, R,
        known, draws.proposal, draws.resample, float(neff_ratio))
    seen, first = ps.seen, ps.first_seen
    if not known.all():
        seen, first = seen.copy(), first.copy()
        seen[ids[~known]], first[ids[~known]] = True, step
    if stats is not None:
        for key, hit in (("mapped", known.any()), ("new", not known.all()), ("resampled", resampled)):
            stats[key] = stats.get(key, 0) + int(hit)
        stats["neff"] = n_eff
    held = ps.held[keep] if resampled and ps.held is not None else ps.held  # held poses follow their particles
    return ParticleSet(pose, cov, logw, lm_mean, lm_cov, seen, first, held)
