"""The centralised batch optimum: every robot's odometry and observations in one factor graph.

The floor the same data allows a fused map: the MAP estimate of all keyframe poses and
landmarks given the robots' noisy controls (composed between observation epochs, with
the control noise ``Q`` propagated into Pose2 tangent space, ``swarm.core.optimum``),
their range-bearing observations (known data association by landmark id) and a tight
prior on each known start pose.  Solved with GTSAM: one iSAM2 pass in time order (so a
long drift cannot trap the solver in a wrong basin), then Levenberg-Marquardt from there.
GTSAM is imported inside the functions (start-up time).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from swarm.core.motion import MotionModel
from swarm.core.optimum import RobotData, RobotTrack, SightingLink, compose, robot_data, sighting_links, sighting_rows
from swarm.core.params import Params
from swarm.run.optimum_graph import SolveOptions, keyframe_factors, pose2, pose_key, sighting_factor

__all__ = ["BatchResult", "RobotTrack", "SolveOptions", "batch_map"]


@dataclass(frozen=True)
class BatchResult:
    """The batch MAP estimate.

    ids : (L,) landmark ids, sorted; xy : (L, 2) positions [m]; cov : (L, 2, 2) marginal
    covariances [m^2] (None when not asked for); poses / times : robot -> (K + 1, 3) keyframe
    poses [m, m, rad] / (K + 1,) their times [s] (row 0 = the start); error : final graph
    error (0.5 sum of squared whitened residuals); iterations : LM iterations;
    solve_s : wall time of the solve [s].
    """

    ids: np.ndarray
    xy: np.ndarray
    cov: np.ndarray | None
    poses: dict[str, np.ndarray]
    times: dict[str, np.ndarray]
    error: float
    iterations: int
    solve_s: float


def _events(data: Sequence[RobotData]) -> list[tuple[int, int]]:
    """(robot index, keyframe) of every keyframe, in time order (ties: robot order)."""
    rows = [(float(d.odometry.t[k]), d.index, k) for d in data for k in range(len(d.odometry.t))]
    return [(i, k) for _, i, k in sorted(rows)]


class _Incremental:
    """The iSAM2 pass: adds keyframes in time order, guessing new values from the estimate."""

    def __init__(self, data: Sequence[RobotData], params: Params, options: SolveOptions,
                 links: Sequence[SightingLink] = ()):
        import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

        isam_params = gtsam.ISAM2Params()
        isam_params.setRelinearizeThreshold(options.relinearize_threshold)
        isam_params.relinearizeSkip = options.relinearize_skip
        # QR, not iSAM2's default Cholesky: Cholesky called well-posed graphs indeterminate (a
        # landmark of paper-square seeds 11, 13 and 18, robots alone, 90+ observations each)
        isam_params.setFactorization("QR")
        self.isam = gtsam.ISAM2(isam_params)
        self.graph, self.new, self.values = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph(), gtsam.Values()
        self.data, self.params, self.options = data, params, options
        self.last = {d.index: np.asarray(d.track.start, float) for d in data}  # latest pose guess
        self.last_key: dict[int, int] = {}  # robot index -> key of its latest keyframe
        self.landmarks: set[int] = set()
        self.inserted: set[int] = set()
        self.links: dict[int, list[tuple[int, object]]] = {}  # pose key -> (the other key, its factor)
        for s in links:
            ka = pose_key(s.a, int(np.searchsorted(data[s.a].odometry.rows, s.row_a)))
            kb = pose_key(s.b, int(np.searchsorted(data[s.b].odometry.rows, s.row_b)))
            f = sighting_factor(ka, kb, s.z, params.sigma_r, params.sigma_b, options)
            self.links.setdefault(ka, []).append((kb, f))
            self.links.setdefault(kb, []).append((ka, f))

    def add(self, i: int, k: int) -> None:
        """Keyframe k of robot i: its factors and initial guesses (pose, first-seen landmarks)."""
        d, p = self.data[i], self.params
        pose = d.track.start if k == 0 else compose(self.last[i], d.odometry.delta[k - 1])
        self.last[i], self.last_key[i] = np.asarray(pose, float), pose_key(i, k)
        self.values.insert(pose_key(i, k), pose2(pose))
        for (r, b), j in zip(d.z[k], d.ids[k]):
            if int(j) not in self.landmarks:
                self.landmarks.add(int(j))
                bearing = pose[2] + b
                guess = pose[:2] + r * np.array([np.cos(bearing), np.sin(bearing)])  # polar to world
                self.values.insert(int(j), guess)
        odo, br = keyframe_factors(d, k, p.sigma_r, p.sigma_b, self.options)
        self.inserted.add(pose_key(i, k))
        sighted = [f for other, f in self.links.get(pose_key(i, k), []) if other in self.inserted]
        for f in odo + br + sighted:  # a sighting joins once both of its poses are in
            self.new.add(f)
            self.graph.add(f)

    def flush(self) -> None:
        """One iSAM2 update with the pending factors and values; refresh each robot's pose guess."""
        import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

        if self.new.size() == 0:
            return
        self.isam.update(self.new, self.values)
        self.new, self.values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for i, key in self.last_key.items():
            q = self.isam.calculateEstimatePose2(key)
            self.last[i] = np.array([q.x(), q.y(), q.theta()])

    def run(self, events: list[tuple[int, int]]):
        """Add every keyframe, updating iSAM2 every ``isam_batch`` keyframes; returns the estimate."""
        for n, (i, k) in enumerate(events, start=1):
            self.add(i, k)
            if n % self.options.isam_batch == 0:
                self.flush()
        self.flush()
        return self.isam.calculateEstimate()


def _levenberg_marquardt(graph, initial, options: SolveOptions):
    """(result Values, iterations) of LM on ``graph`` from ``initial``."""
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(options.relative_tol)
    lm.setAbsoluteErrorTol(options.absolute_tol)
    lm.setMaxIterations(options.max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm)
    result = optimizer.optimize()
    return result, int(optimizer.iterations())


def _result(graph, values, data, ids, options: SolveOptions, iterations: int, t0: float) -> BatchResult:
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    xy = np.array([values.atPoint2(int(j)) for j in ids]).reshape(-1, 2)
    cov = None
    if options.marginals and len(ids):
        marginals = gtsam.Marginals(graph, values)
        cov = np.array([marginals.marginalCovariance(int(j)) for j in ids])
    poses, times = {}, {}
    for d in data:
        rows = []
        for k in range(len(d.odometry.t)):
            q = values.atPose2(pose_key(d.index, k))
            rows.append([q.x(), q.y(), q.theta()])
        poses[d.track.robot], times[d.track.robot] = np.array(rows).reshape(-1, 3), d.odometry.t
    return BatchResult(ids, xy, cov, poses, times, float(graph.error(values)), iterations,
                       time.perf_counter() - t0)


def batch_map(tracks: Sequence[RobotTrack], params: Params, motion: MotionModel,
              options: SolveOptions = SolveOptions()) -> BatchResult:
    """The centralised batch MAP map of ``tracks`` (one per robot; known association, known starts).

    params : sigma_r [m], sigma_b [rad] of the sensor and Q (2, 2) of the controls per step;
    motion : the vehicle model the controls drive (BicycleModel / UnicycleModel).
    Keyframes: the start and every observed frame (with ``options.sightings`` also both ends of
    every robot sighting, one BearingRangeFactorPose2 each); the controls between two keyframes
    are composed into one BetweenFactorPose2.
    """
    t0 = time.perf_counter()
    links = sighting_links(tracks) if options.sightings else []
    extra = sighting_rows(links, len(tracks))
    data = [robot_data(tr, i, motion, params.Q, options.odometry_floor, extra[i]) for i, tr in enumerate(tracks)]
    incremental = _Incremental(data, params, options, links)
    initial = incremental.run(_events(data))
    values, iterations = _levenberg_marquardt(incremental.graph, initial, options)
    ids = np.array(sorted(incremental.landmarks), dtype=np.int64)
    return _result(incremental.graph, values, data, ids, options, iterations, t0)
