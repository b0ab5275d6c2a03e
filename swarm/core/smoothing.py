"""Feedback by smoothing the robot's map along its path (``--feedback smooth``).

A landmark's error in a robot's map is, to first order, the error of the robot's pose while it
mapped it: a global rigid correction g(t) = (tx, ty, phi) [m, m, rad] that takes what the robot
estimated at step t to the truth, x_true = x + (tx, ty) + phi J x (J = [[0, -1], [1, 0]]; a
rotation phi about the origin, then a shift). g is a random walk along the path: the control noise
of step s perturbs the pose p_s by e_s ~ N(0, Gu Q Gu^T) and turns everything after s about p_s,
which is the increment B(p_s) e_s of g with B(p) = [[1, 0, p_y], [0, 1, -p_x], [0, 0, 1]]. So
g ~ GP(0, k) with k(t, t') = C(min(t, t')), C(t) = C0 + sum_{s < t} B(p_s) Gu Q Gu^T B(p_s)^T
(``DriftTrack``).

Peers' estimates of landmarks we mapped are observations of g at our first-observation steps:
y_j = z_j - a_j = H_j g(t_j) + noise, H_j = [I, J a_j] (2x3), with a_j our estimate (paper eq. 15)
and z_j the peers' information-weighted estimate under the rule's robot weights (a robot the rule
leaves out, by trust or the per-landmark gate, has weight 0); noise R_j = Z_j + A_j, Z_j the peers'
combined honest covariance and A_j our particles' covariance (spread + mean EKF covariance).
The posterior mean of g at every landmark we mapped (the Gaussian-process / linear smoother),
g_l = sum_j k(t_l, t_j) H_j^T alpha,  alpha = (H K H^T + R)^-1 y,
moves it by H_l g_l, the ones no peer has seen included: a correction found where the swarm knows
a landmark better (near another robot's start) spreads back along our path, as a smoother would.
The robot's current pose moves by g(now) too, so new landmarks are mapped in the corrected frame.
Rounds do not compound: each solves for the whole correction g of the map as it would be without
the corrections A already applied (kept in ``DriftTrack``) and moves it by H (g - A).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from swarm.core.feedback import honest_covariances
from swarm.core.frames import Frame
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap, local_estimates, spread_covariances
from swarm.core.gauss import inv2
from swarm.core.motion import MotionModel
from swarm.core.optimum import JACOBIAN_STEP, increments

J = np.array([[0.0, -1.0], [1.0, 0.0]])  # a rotation by +90 degrees: d(R(phi) x)/d phi at phi = 0
FLUSH_EVERY = 256  # frames a DriftTrack holds before adding them to C


def control_jacobians(frames: Sequence[Frame], motion: MotionModel, headings: np.ndarray) -> np.ndarray:
    """Gu (K, 3, 2) = d move / d control of each frame, at the heading (K,) [rad] before it.

    move(p, u) = p (+) move(0, u) for both models, so Gu = rot(phi) d move(0, u) / du, the body
    Jacobian by central differences of ``optimum.increments`` (vectorised over frames).
    """
    Jb = np.empty((len(frames), 3, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = JACOBIAN_STEP
        Jb[:, :, j] = (increments(frames, motion, e) - increments(frames, motion, -e)) / (2 * JACOBIAN_STEP)
    c, s = np.cos(headings), np.sin(headings)
    out = Jb.copy()
    out[:, 0], out[:, 1] = c[:, None] * Jb[:, 0] - s[:, None] * Jb[:, 1], s[:, None] * Jb[:, 0] + c[:, None] * Jb[:, 1]
    return out


class DriftTrack:
    """C(t) of the module docstring, one (3, 3) matrix per applied frame [m^2, m rad, rad^2].

    frames : how many frames the robot will apply; c0 : (3, 3) covariance of g at the start;
    start : (3,) the start pose; motion, Q : the filter's vehicle model and control noise (2, 2).
    Frames are kept until C is needed, then added in one vectorised pass.
    """

    def __init__(self, frames: int, c0: np.ndarray, start: np.ndarray, motion: MotionModel,
                 Q: np.ndarray) -> None:
        self.steps = np.zeros(frames + 1, np.int64)  # frame step of each row (row 0: the start)
        self.C = np.zeros((frames + 1, 3, 3))
        self.C[0] = c0
        self.n = 0  # frames added to C
        self.motion, self.Q = motion, np.asarray(Q, float)
        self._pose = np.asarray(start, float)  # the estimated pose after frame n
        self._pending: list[tuple[Frame, np.ndarray]] = []
        self.applied_now = np.zeros(3)  # correction A_now applied to the pose so far
        self.applied: dict[int, np.ndarray] = {}  # landmark id -> correction A_l applied to it so far

    def advance(self, frame: Frame, pose: np.ndarray) -> None:
        """Frame ``frame`` was applied; ``pose`` (3,) is the estimate after it [m, m, rad]."""
        self._pending.append((frame, np.asarray(pose, float)))
        if len(self._pending) >= FLUSH_EVERY:
            self.flush()

    def flush(self) -> None:
        """Add the pending frames: C_k = C_(k-1) + B(p_k) Gu_k Q Gu_k^T B(p_k)^T."""
        if not self._pending:
            return
        frames = [f for f, _ in self._pending]
        after = np.array([p for _, p in self._pending])
        before = np.vstack([self._pose[None], after[:-1]])
        B = np.zeros((len(frames), 3, 3))
        B[:, 0, 0] = B[:, 1, 1] = B[:, 2, 2] = 1.0
        B[:, 0, 2], B[:, 1, 2] = after[:, 1], -after[:, 0]  # B(p) = [[1, 0, p_y], [0, 1, -p_x], [0, 0, 1]]
        Bg = B @ control_jacobians(frames, self.motion, before[:, 2])
        inc = Bg @ self.Q @ Bg.transpose(0, 2, 1)
        rows = slice(self.n + 1, self.n + 1 + len(frames))
        self.C[rows] = self.C[self.n] + np.cumsum(inc, axis=0)
        self.steps[rows] = [f.step for f in frames]
        self.n += len(frames)
        self._pose, self._pending = after[-1], []

    def applied_to(self, ids: np.ndarray) -> np.ndarray:
        """A_l (K, 3) of landmarks ``ids``: what has been applied to each; a landmark mapped since
        the last correction inherited the pose's, A_now."""
        return np.array([self.applied.get(int(i), self.applied_now) for i in ids]).reshape(-1, 3)

    def commit(self, ids: np.ndarray, g: np.ndarray, g_now: np.ndarray) -> None:
        """The corrections g (K, 3) of landmarks ``ids`` and g_now (3,) of the pose are now applied."""
        self.applied.update({int(i): row for i, row in zip(ids, np.asarray(g, float).copy())})
        self.applied_now = np.asarray(g_now, float).copy()

    def rows(self, steps: np.ndarray) -> np.ndarray:
        """Row of C in force at each step (K,): the last frame at or before it."""
        self.flush()
        return np.maximum(np.searchsorted(self.steps[: self.n + 1], steps, side="right") - 1, 0)

    def state_dict(self) -> dict:
        """The arrays (for a checkpoint)."""
        self.flush()
        ids = np.array(sorted(self.applied), np.int64)
        return {"steps": self.steps.copy(), "C": self.C.copy(), "n": self.n, "pose": self._pose.copy(),
                "applied_now": self.applied_now.copy(), "applied_ids": ids, "applied": self.applied_to(ids)}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        self.steps, self.C, self.n = np.asarray(d["steps"]).copy(), np.asarray(d["C"]).copy(), int(d["n"])
        self._pose, self._pending = np.asarray(d["pose"], float), []
        self.applied_now = np.asarray(d["applied_now"], float).copy()
        self.applied = {int(i): np.asarray(r, float).copy() for i, r in zip(d["applied_ids"], d["applied"])}


def peer_estimates(own: str, maps: dict[str, RobotMap], fused: FusedMap,
                   params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """(z (L, 2) [m], Z (L, 2, 2) [m^2]) per fused landmark: the peers' (all but ``own``)
    information-weighted estimate z = Z sum_c W_c A_c^-1 a_c, Z = (sum_c W_c A_c^-1)^-1, with W_c
    the rule's weights and A_c the honest covariances (``feedback.honest_covariances``); rows no
    peer took part in are NaN."""
    info, vec = np.zeros((len(fused.ids), 2, 2)), np.zeros((len(fused.ids), 2))
    for c, robot in enumerate(fused.robots):
        m = maps.get(robot)
        if robot == own or m is None or not len(m.ids):
            continue
        rows = np.minimum(np.searchsorted(fused.ids, m.ids), len(fused.ids) - 1)
        ok = fused.ids[rows] == m.ids
        w = fused.weights[rows[ok], c][:, None, None]
        a_inv = w * inv2(honest_covariances(m, params)[ok])  # W_c A_c^-1
        info[rows[ok]] += a_inv
        vec[rows[ok]] += (a_inv @ local_estimates(m)[ok][..., None])[..., 0]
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
    t = track.rows(own.first_seen)  # (flushes the track: C is complete up to now)
    ta = t[anchor]
    Kaa = track.C[np.minimum(ta[:, None], ta[None, :])]  # k(t_i, t_j) = C(min(t_i, t_j)), (n, n, 3, 3)
    S = np.einsum("iab,ijbc,jdc->iajd", Ha, Kaa, Ha).reshape(2 * n, 2 * n)  # H K H^T
    S[np.arange(2 * n)[:, None] // 2 == np.arange(2 * n)[None, :] // 2] += R.reshape(-1)  # + R
    alpha = np.linalg.solve(S, y.reshape(-1)).reshape(n, 2)  # (H K H^T + R)^-1 y
    HtA = np.einsum("jab,ja->jb", Ha, alpha)  # H_j^T alpha_j, (n, 3)
    g = np.einsum("ljab,jb->la", track.C[np.minimum(t[:, None], ta[None, :])], HtA)  # g_l, (L, 3)
    g_now = (track.C[np.minimum(track.n, ta)].transpose(0, 2, 1) @ HtA[..., None]).sum(axis=0)[:, 0]
    shift, pose_move = np.einsum("lab,lb->la", H, g - before), g_now - track.applied_now  # H (g - A)
    track.commit(own.ids, g, g_now)
    return own.ids.astype(np.int64), shift, pose_move
