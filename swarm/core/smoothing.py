"""Feedback by smoothing the robot's map along its path (``--feedback smooth``).

A landmark's error in a robot's map is, to first order, the error of the robot's pose while it
observed it: a global rigid correction g(t) = (tx, ty, phi) [m, m, rad] that takes what the robot
estimated at step t to the truth, x_true = x + (tx, ty) + phi J x (J = [[0, -1], [1, 0]]; a
rotation phi about the origin, then a shift). g is a random walk along the path with increments
dC_s (``swarm.core.drift``: the control noise, turned about the pose of each step). A landmark's
estimate averages its observations (information 1 / r^2 each) over its first pass, so its error is
e_l = sum_s S_l(s) dg_s with S_l(s) the share of that weight in time bins >= s, and
k(l, m) = Cov(e_l, e_m) = C0 + sum_s S_l(s) S_m(s) dC_s; the current pose has S = 1. (Later passes,
loop closures and, on MRCLAM, the constant re-observation of every landmark, are left out: counted
in, no landmark keeps the small early variance that holds the swarm's common frame, and MRCLAM's
maps diverged.)

Peers' estimates of landmarks we mapped observe these errors: y_j = z_j - a_j = H_j e_j + noise,
H_j = [I, J a_j] (2x3), with a_j our estimate (paper eq. 15) and z_j the peers' information-weighted
estimate under the rule's robot weights (a robot the rule leaves out, by trust or the per-landmark
gate, has weight 0); noise R_j = Z_j + A_j, Z_j the peers' combined honest covariance and A_j our
particles' covariance (spread + mean EKF covariance). The posterior mean (the Gaussian-process /
linear smoother) g_l = sum_j k(l, j) H_j^T alpha, alpha = (H K H^T + R)^-1 y, moves every landmark
we mapped by H_l g_l, the ones no peer has seen included: a correction found where the swarm knows
a landmark better (near another robot's start) spreads back along our path, as a smoother would.
The robot's current pose moves by g(now) too, so new landmarks are mapped in the corrected frame.
Rounds do not compound: each solves for the whole correction g of the map as it would be without
the corrections A already applied (kept in ``DriftTrack``) and moves it by H (g - A).
"""
from __future__ import annotations

import numpy as np

from swarm.core.drift import DriftTrack
from swarm.core.feedback import weighted_information
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap, local_estimates, spread_covariances
from swarm.core.gauss import inv2
from swarm.core.geometry import wrap_angle

J = np.array([[0.0, -1.0], [1.0, 0.0]])  # a rotation by +90 degrees: d(R(phi) x)/d phi at phi = 0


def corrected_poses(pose: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Poses (N, 3) moved by the correction g = (tx, ty, phi): x + (tx, ty) + phi J x, heading + phi."""
    out = pose.copy()
    out[:, :2] += g[:2] + g[2] * pose[:, :2] @ J.T  # x + t + phi J x
    out[:, 2] = wrap_angle(pose[:, 2] + g[2])
    return out


def peer_estimates(own: str, maps: dict[str, RobotMap], fused: FusedMap,
                   params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """(z (L, 2) [m], Z (L, 2, 2) [m^2]) per fused landmark: the peers' (all but ``own``)
    information-weighted estimate z = Z sum_c W_c A_c^-1 a_c, Z = (sum_c W_c A_c^-1)^-1
    (``feedback.weighted_information``); rows no peer took part in are NaN."""
    info, vec = weighted_information(maps, fused, params, skip=own)
    has = info[:, 0, 0] > 0
    Z = np.full_like(info, np.nan)
    Z[has] = inv2(info[has])
    z = np.full_like(vec, np.nan)
    z[has] = (Z[has] @ vec[has][..., None])[..., 0]
    return z, Z


def _design(a: np.ndarray) -> np.ndarray:
    """H (K, 2, 3) = [I, J a] per landmark estimate a (K, 2): d (a + t + phi J a) / d (t, phi)."""
    H = np.zeros((len(a), 2, 3))
    H[:, 0, 0] = H[:, 1, 1] = 1.0
    H[:, :, 2] = a @ J.T  # J a
    return H


def smooth_shift(own: RobotMap, maps: dict[str, RobotMap], fused: FusedMap, params: FusionParams,
                 track: DriftTrack) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (K,), shift (K, 2) [m], g_now (3,)): how far each landmark of ``own`` moves now, and the
    correction (tx, ty, phi) of the current pose (module docstring); records them in ``track`` as
    applied. Nothing moves (K = 0) when no peer has an estimate of a landmark we mapped.

    The smoother sees the map as it would be without the corrections A applied in earlier rounds
    (y_raw = y + H A) and moves it by the difference H (g - A): the same peers' estimates a second
    time move nothing, so a round does not count again what an earlier one used.
    """
    z, Z = peer_estimates(own.robot, maps, fused, params)
    rows = np.minimum(np.searchsorted(fused.ids, own.ids), max(len(fused.ids) - 1, 0))
    anchor = np.zeros(len(own.ids), bool)
    if len(fused.ids):
        anchor = (fused.ids[rows] == own.ids) & ~np.isnan(z[rows, 0])
    if not anchor.any():
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(3)
    a = local_estimates(own)  # eq. 15
    A = spread_covariances(own) + np.asarray(own.covariances, float)
    H = _design(a)
    before = track.applied_to(own.ids)  # A_l, (L, 3)
    y = z[rows[anchor]] - a[anchor] + np.einsum("jab,jb->ja", H[anchor], before[anchor])  # y_raw = z - a + H A
    R = Z[rows[anchor]] + A[anchor]  # R_j = Z_j + A_j
    Ha, n = H[anchor], int(anchor.sum())
    S, dC, c0 = track.survival(own.ids, own.first_seen), track.bin_increments(), track.C[0]
    Sa = S[anchor]
    nb = len(dC)
    Kaa = ((Sa[:, None, :] * Sa[None, :, :]) @ dC.reshape(nb, 9)).reshape(n, n, 3, 3) + c0  # C0 + sum_s S_i S_j dC_s
    S_mat = np.einsum("iab,ijbc,jdc->iajd", Ha, Kaa, Ha).reshape(2 * n, 2 * n)  # H K H^T
    S_mat[np.arange(2 * n)[:, None] // 2 == np.arange(2 * n)[None, :] // 2] += R.reshape(-1)  # + R
    alpha = np.linalg.solve(S_mat, y.reshape(-1)).reshape(n, 2)  # (H K H^T + R)^-1 y
    HtA = np.einsum("jab,ja->jb", Ha, alpha)  # H_j^T alpha_j, (n, 3)
    w = (dC @ (Sa.T @ HtA)[..., None])[..., 0]  # w_s = dC_s sum_j S_j(s) H_j^T alpha_j, (bins, 3)
    base = c0 @ HtA.sum(axis=0)  # the C0 part of every k(., j)
    g = S @ w + base  # g_l = sum_j k(l, j) H_j^T alpha_j = sum_s S_l(s) w_s + C0 sum_j H_j^T alpha_j
    g_now = w.sum(axis=0) + base  # k(now, j): S_now(s) = 1
    shift, pose_move = np.einsum("lab,lb->la", H, g - before), g_now - track.applied_now  # H (g - A)
    track.commit(own.ids, g, g_now)
    return own.ids.astype(np.int64), shift, pose_move
