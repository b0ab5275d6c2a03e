"""The drift model of ``swarm.core.smoothing``: C(t), the covariance of the global rigid
correction g(t) = (tx, ty, phi) of what a robot estimated at step t, accumulated from its control
noise along its estimated path, and each landmark's observation-time histogram (its first pass).

C(t) = C0 + sum_{s < t} B(p_s) Gu Q Gu^T B(p_s)^T, B(p) = [[1, 0, p_y], [0, 1, -p_x], [0, 0, 1]]:
the control noise of step s perturbs the pose p_s by e_s ~ N(0, Gu Q Gu^T) and turns everything
after s about p_s, which is the increment B(p_s) e_s of g.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from swarm.core.frames import Frame
from swarm.core.motion import MotionModel
from swarm.core.optimum import JACOBIAN_STEP, increments

FLUSH_EVERY = 256  # frames a DriftTrack holds before adding them to C
BIN_FRAMES = 40  # frames per bin of a landmark's observation-time histogram
GAP_FRAMES = 200  # a landmark unseen for more frames than this has ended its first pass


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
        self.hist = np.zeros((0, frames // BIN_FRAMES + 1))  # (ids, bins): sum of 1 / r^2 of its observations
        self.last = np.zeros(0, np.int64)  # row of each landmark's last first-pass observation; -1 none, -2 over

    def advance(self, frame: Frame, pose: np.ndarray) -> None:
        """Frame ``frame`` was applied; ``pose`` (3,) is the estimate after it [m, m, rad]."""
        self._pending.append((frame, np.asarray(pose, float)))
        if frame.observed and len(frame.ids):
            self._first_pass(np.asarray(frame.ids, np.int64), np.asarray(frame.z, float)[:, 0])
        if len(self._pending) >= FLUSH_EVERY:
            self.flush()

    def _first_pass(self, ids: np.ndarray, ranges: np.ndarray) -> None:
        """Add this frame's observations (ids (K,), ranges (K,) [m]) to the landmarks' histograms,
        for as long as each landmark's first pass lasts (no gap of more than GAP_FRAMES)."""
        row = self.n + len(self._pending)
        if ids.max() >= len(self.hist):
            grow = int(ids.max()) + 1 - len(self.hist)
            self.hist = np.vstack([self.hist, np.zeros((grow, self.hist.shape[1]))])
            self.last = np.concatenate([self.last, np.full(grow, -1, np.int64)])
        last = self.last[ids]
        self.last[ids[(last >= 0) & (row - last > GAP_FRAMES)]] = -2  # back after a gap: the first pass is over
        fresh = self.last[ids] != -2
        ids, ranges = ids[fresh], ranges[fresh]
        self.last[ids] = row
        b = min(row // BIN_FRAMES, self.hist.shape[1] - 1)
        np.add.at(self.hist[:, b], ids, 1.0 / np.maximum(ranges, 0.1) ** 2)  # an observation's weight ~ 1 / r^2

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

    def survival(self, ids: np.ndarray, first_seen: np.ndarray) -> np.ndarray:
        """S (K, bins so far): S_l(s) = the share of landmark l's observation weight (1 / r^2) in
        bins >= s. Its estimate averages the pose errors of its observations, sum_b w_lb g(b) =
        sum_s S_l(s) dg_s, so Cov = sum_s S_l(s) S_m(s) dC_s. A landmark the track saw no
        observation of: all weight at its first observation."""
        self.flush()
        nb = self.n // BIN_FRAMES + 1
        ids = np.asarray(ids, np.int64)
        h = np.zeros((len(ids), nb))
        known = ids < len(self.hist)
        h[known] = self.hist[ids[known], :nb]
        tot = h.sum(axis=1)
        none = tot <= 0
        h[none, np.minimum(self.rows(np.asarray(first_seen)[none]) // BIN_FRAMES, nb - 1)] = 1.0
        tot[none] = 1.0
        before = np.cumsum(h, axis=1) - h  # weight in bins < s
        return 1.0 - before / tot[:, None]

    def bin_increments(self) -> np.ndarray:
        """dC_s (bins so far, 3, 3): C at the end of bin s minus C at its start."""
        self.flush()
        edges = np.minimum(np.arange(self.n // BIN_FRAMES + 2) * BIN_FRAMES, self.n)
        return self.C[edges[1:]] - self.C[edges[:-1]]

    def rows(self, steps: np.ndarray) -> np.ndarray:
        """Row of C in force at each step (K,): the last frame at or before it."""
        self.flush()
        return np.maximum(np.searchsorted(self.steps[: self.n + 1], steps, side="right") - 1, 0)

    def state_dict(self) -> dict:
        """The arrays (for a checkpoint)."""
        self.flush()
        ids = np.array(sorted(self.applied), np.int64)
        return {"steps": self.steps.copy(), "C": self.C.copy(), "n": self.n, "pose": self._pose.copy(),
                "applied_now": self.applied_now.copy(), "applied_ids": ids, "applied": self.applied_to(ids),
                "hist": self.hist.copy(), "last": self.last.copy()}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        self.steps, self.C, self.n = np.asarray(d["steps"]).copy(), np.asarray(d["C"]).copy(), int(d["n"])
        self._pose, self._pending = np.asarray(d["pose"], float), []
        self.applied_now = np.asarray(d["applied_now"], float).copy()
        self.applied = {int(i): np.asarray(r, float).copy() for i, r in zip(d["applied_ids"], d["applied"])}
        self.hist = np.asarray(d["hist"], float).copy()
        self.last = np.asarray(d["last"], np.int64).copy()
