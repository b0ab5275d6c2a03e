"""The batch optimum's inputs, pure numpy: keyframes, composed controls and their covariance.

The centralised batch optimum (``swarm.run.optimum``, solved with GTSAM) puts every honest
robot's odometry and observations in one factor graph; this module turns a robot's frames
into that graph's inputs (numpy only: GTSAM stays out of the core).

Poses are SE(2) elements (x [m], y [m], theta [rad]).  Both motion models of
``swarm.core.motion`` are left-invariant -- ``move(p, u, dt) = p (+) move(0, u, dt)`` --
so one control step is a body-frame increment ``d(u) = move(0, u, dt)`` and the
odometry between two keyframes is the composition ``d_1 (+) ... (+) d_n``.
Covariances live in GTSAM's Pose2 tangent space (``Logmap``), the chart in which
``BetweenFactorPose2`` measures its error.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from swarm.core.frames import Frame
from swarm.core.geometry import wrap_angle
from swarm.core.motion import BicycleModel, MotionModel, UnicycleModel

JACOBIAN_STEP = 1e-6  # h of the central differences [control units]
# sigmas [m, m, rad] added to every odometry factor: a one-step interval has rank 2, and a
# 4-step bicycle interval's thinnest direction is only ~4e-5 m, so the floor must stay far below
# it (1e-4 m lowered the mean factor error at the truth on paper-square from 1.47 to 1.31).
ODOMETRY_FLOOR = (1e-6, 1e-6, 1e-7)


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a (+) b (..., 3): b expressed in a's frame, then in the world."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]  # t_a + R(theta_a) t_b
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """a^-1 (..., 3): (-R(theta)^T t, -theta)."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 (+) b (..., 3), GTSAM's ``a.between(b)``."""
    return compose(inverse(a), b)


def logmap(a: np.ndarray) -> np.ndarray:
    """Pose2 Logmap (..., 3) -> (v_x, v_y, omega) with t = V(omega) v.

    V^-1 = [[h cot h, h], [-h, h cot h]] with h = omega / 2.
    """
    w = wrap_angle(a[..., 2])
    h = 0.5 * w
    small = np.abs(h) < 1e-4
    safe = np.where(small, 1.0, h)
    hcot = np.where(small, 1.0 - h * h / 3.0, safe / np.tan(safe))  # h cot h = 1 - h^2/3 + O(h^4)
    vx = hcot * a[..., 0] + h * a[..., 1]
    vy = -h * a[..., 0] + hcot * a[..., 1]
    return np.stack([vx, vy, w], axis=-1)


def _bicycle(model: BicycleModel, u: np.ndarray, dt: np.ndarray) -> np.ndarray:
    step = u[:, 0] * dt  # V dt
    return np.column_stack([step * np.cos(u[:, 1]), step * np.sin(u[:, 1]),  # eq. 1 from the origin
                            wrap_angle(step * np.sin(u[:, 1]) / model.wheelbase)])


def _unicycle(model: UnicycleModel, u: np.ndarray, dt: np.ndarray) -> np.ndarray:
    return np.column_stack([u[:, 0] * dt, np.zeros_like(dt), wrap_angle(u[:, 1] * dt)])  # (v dt, 0, omega dt)


VECTORISED = {BicycleModel: _bicycle, UnicycleModel: _unicycle}  # same formulas as motion.move


def increments(frames: Sequence[Frame], motion: MotionModel, du: np.ndarray | None = None) -> np.ndarray:
    """Body-frame increments (N, 3) d_i = move(0, u_i + du, dt_i) of the frames' controls.

    du : (2,) perturbation added to every control (None: the measured controls).  The two
    models of ``swarm.core.motion`` are evaluated vectorised; any other calls ``move`` per frame.
    """
    u = np.array([f.control for f in frames], dtype=float).reshape(-1, 2) + (0.0 if du is None else du)
    dt = np.array([f.dt for f in frames], dtype=float)
    fast = VECTORISED.get(type(motion))
    if fast is not None:
        return fast(motion, u, dt)
    zero = np.zeros((1, 3))
    return np.array([motion.move(zero, ui, dti)[0] for ui, dti in zip(u, dt)]).reshape(-1, 3)


def cumulative(d: np.ndarray) -> np.ndarray:
    """Prefix compositions (N + 1, 3): G_0 = identity, G_i = d_1 (+) ... (+) d_i."""
    theta = np.concatenate([[0.0], np.cumsum(d[:, 2])])  # theta_i = sum_j<=i dtheta_j (unwrapped)
    c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
    step = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])  # R(theta_{i-1}) t_i
    xy = np.vstack([np.zeros((1, 2)), np.cumsum(step, axis=0)])
    return np.column_stack([xy, wrap_angle(theta)])


@dataclass(frozen=True)
class Odometry:
    """One robot's keyframes and the odometry between them.

    rows : (K + 1,) keyframe k is the state after ``rows[k]`` frames (rows[0] = 0, the start).
    t : (K + 1,) keyframe times [s] (t[0] = the start of the first control).
    delta : (K, 3) measured relative pose from keyframe k to k + 1 [m, m, rad].
    cov : (K, 3, 3) its covariance in the Pose2 tangent space [m^2, rad^2].
    """

    rows: np.ndarray
    t: np.ndarray
    delta: np.ndarray
    cov: np.ndarray


def keyframe_rows(frames: Sequence[Frame], extra: Sequence[int] = ()) -> np.ndarray:
    """Keyframe rows (K + 1,): 0 (the start), i + 1 for every observed frame i, and the ``extra``
    rows (robot sightings: ``sighting_links``), sorted, unique."""
    rows = np.concatenate([[0], 1 + np.flatnonzero([f.observed for f in frames]), np.asarray(extra, np.int64)])
    return np.unique(rows.astype(np.int64))


def _control_jacobians(frames, motion, d, G, end) -> np.ndarray:
    """J_i (N, 3, 2) = d Logmap(rel0^-1 rel(u + du)) / d du_i by central differences.

    With rel = A d_i B (A, B the steps before / after i in its interval),
    rel0^-1 rel(u_i + du) = B^-1 d_i^-1 d_i(u_i + du) B, B = G_i^-1 G_end(i).
    """
    B = between(G[1:], G[end])
    J = np.empty((len(frames), 3, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = JACOBIAN_STEP
        sides = []
        for sign in (1.0, -1.0):
            x = between(d, increments(frames, motion, sign * e))  # d_i^-1 d_i(u_i +- h e_j)
            sides.append(logmap(compose(inverse(B), compose(x, B))))
        J[:, :, j] = (sides[0] - sides[1]) / (2.0 * JACOBIAN_STEP)  # central difference
    return J


def keyframe_odometry(frames: Sequence[Frame], motion: MotionModel, Q: np.ndarray,
                      floor=ODOMETRY_FLOOR, extra: Sequence[int] = ()) -> Odometry:
    """Odometry between the keyframes of one robot's frames (trailing controls are dropped).

    Q : (2, 2) control noise covariance per step; floor : (3,) sigmas
    added to each factor (keeps single-step intervals, rank 2, invertible); extra : more keyframe
    rows (``keyframe_rows``). Sigma_k = sum_{i in interval k} J_i Q J_i^T + diag(floor^2).
    """
    rows = keyframe_rows(frames, extra)
    t0 = frames[0].t - frames[0].dt if frames else 0.0
    times = np.concatenate([[t0], [frames[r - 1].t for r in rows[1:]]])
    used = list(frames[: rows[-1]])
    d = increments(used, motion)
    G = cumulative(d)
    delta = between(G[rows[:-1]], G[rows[1:]])
    interval = np.searchsorted(rows[1:], np.arange(1, len(used) + 1))  # frame i -> its interval k
    cov = np.tile(np.diag(np.square(np.asarray(floor, float))), (len(rows) - 1, 1, 1))
    if used:
        J = _control_jacobians(used, motion, d, G, rows[1:][interval])
        np.add.at(cov, interval, J @ Q @ np.swapaxes(J, 1, 2))  # J Q J^T summed per interval
    return Odometry(rows, times, delta, cov)


@dataclass(frozen=True)
class RobotTrack:
    """One robot's data: id, start pose (3,) [m, m, rad] and its frames in time order."""

    robot: str
    start: np.ndarray
    frames: Sequence[Frame]


@dataclass(frozen=True)
class RobotData:
    """A track turned into graph inputs.

    index : the robot's position in the batch (part of its pose keys).
    odometry : keyframes and the odometry between them.
    z : per keyframe, (K_k, 2) range [m], bearing [rad]; ids : per keyframe (K_k,) landmark ids.
    """

    track: RobotTrack
    index: int
    odometry: Odometry
    z: list[np.ndarray]
    ids: list[np.ndarray]


def robot_data(track: RobotTrack, index: int, motion: MotionModel, Q: np.ndarray,
               floor=ODOMETRY_FLOOR, extra: Sequence[int] = ()) -> RobotData:
    """Keyframe odometry (Q (2, 2) per-step control noise, floor (3,) sigmas; ``extra`` keyframe rows)
    and per-keyframe observations."""
    odo = keyframe_odometry(track.frames, motion, Q, floor, extra)
    empty = (np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
    obs = [empty] + [(track.frames[r - 1].z, track.frames[r - 1].ids) for r in odo.rows[1:]]
    return RobotData(track, index, odo, [o[0] for o in obs], [np.asarray(o[1], np.int64) for o in obs])


@dataclass(frozen=True)
class SightingLink:
    """A robot sighting as a factor between two robots' poses: observer track a after ``row_a`` of
    its frames (the frame that carries it), the seen track b after ``row_b`` of its frames (its last
    frame at or before that time), z (2,) range [m], bearing [rad]."""

    a: int
    row_a: int
    b: int
    row_b: int
    z: np.ndarray


def sighting_links(tracks: Sequence[RobotTrack], max_gap_s: float = 0.25) -> list[SightingLink]:
    """Every sighting in ``tracks``' frames of another robot of ``tracks`` whose frames have one within
    ``max_gap_s`` [s] before it (the filters' rule, ``swarm.core.sightings``); in frame order."""
    index = {tr.robot: i for i, tr in enumerate(tracks)}
    times = [np.array([f.t for f in tr.frames]) for tr in tracks]
    out = []
    for a, tr in enumerate(tracks):
        for n, f in enumerate(tr.frames):
            for peer, z in zip(f.robots_seen, f.z_robots):
                b = index.get(peer)
                if b is None or b == a:
                    continue
                row_b = int(np.searchsorted(times[b], f.t, side="right"))  # state after row_b frames
                if row_b and f.t - times[b][row_b - 1] <= max_gap_s:
                    out.append(SightingLink(a, n + 1, b, row_b, np.asarray(z, float)))
    return out


def sighting_rows(links: Sequence[SightingLink], n_tracks: int) -> list[list[int]]:
    """Per track, the keyframe rows its links need (``keyframe_rows``' extra)."""
    rows: list[list[int]] = [[] for _ in range(n_tracks)]
    for s in links:
        rows[s.a].append(s.row_a)
        rows[s.b].append(s.row_b)
    return rows
