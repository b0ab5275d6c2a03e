"""A robot's own data as one factor graph, solved as it goes, and its landmarks' condensed marginal.

The ``ddf`` fusion rule (``swarm.core.fusion.ddf``, after DDF-SAM, Cunningham et al.) fuses what
each robot's own data says about the landmarks: the Gaussian marginal over all its landmarks of
the MAP of its own graph (its start prior, its odometry between observation epochs, its
range-bearing observations: the graph of ``swarm.run.optimum_solve`` for one robot), linearised
at that graph's estimate. Robots' data are disjoint, so adding their marginals' information
counts nothing twice, whatever the robots fold back into their filters: a robot's graph never
takes in a peer's estimate. With known starts the sum is the centralised batch MAP of the
landmarks, up to linearisation (docs/design.md, "ddf").

GTSAM lives here, out of the pure core: ``SoloSmoother`` is the core's ``Condenser``
(``swarm.core.fusion.ddf``), made by ``swarm.run.setup``. The marginal is taken on the whole
graph (``gtsam.Marginals``: 21 ms for 1,125 keyframes), so a round makes a new one only when the
graph has grown by ``REFRESH`` since the last (and at the run's last round): the cost of a run is
then a few times that of its last marginal, not one per round.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from swarm.core.frames import Frame
from swarm.core.fusion.types import Condensed
from swarm.core.motion import MotionModel
from swarm.core.optimum import RobotTrack, compose, robot_data
from swarm.core.params import Params
from swarm.run.optimum_graph import START_SIGMA, SolveOptions, pose2, pose_key, range_bearing_noise

REFRESH = 1.25  # a new marginal once the graph has this many times the keyframes of the last one
# sigmas [m, m, rad] added to every odometry factor: the batch's (swarm.core.optimum.ODOMETRY_FLOOR,
# 1e-6 m) left the marginal's Cholesky "indeterminate" on MRCLAM (a robot standing still for a few
# keyframes, tests/data/mrclam_slice r5); 1e-5 m is still below a bicycle interval's thinnest direction
FLOOR = (1e-5, 1e-5, 1e-6)


class SoloSmoother:
    """iSAM2 on one robot's own frames; ``exact()`` / ``latest()`` -> the landmarks' joint marginal.

    start : (3,) the known start pose [m, m, rad]; params : sigma_r [m], sigma_b [rad], Q (2, 2);
    motion : the filter's vehicle model. Frames are added as they come (``add``) and go into
    the graph at the next marginal, up to the last observation epoch (the keyframes of
    ``swarm.core.optimum.keyframe_odometry``).
    """

    def __init__(self, start: np.ndarray, params: Params, motion: MotionModel,
                 options: SolveOptions = SolveOptions(odometry_floor=FLOOR)) -> None:
        self.params, self.motion, self.options = params, motion, options
        self.start = np.asarray(start, float)
        self._reset()

    def _reset(self) -> None:
        """An empty graph but the start prior; no frames."""
        import gtsam  # lazy: gtsam ~0.2 s, only for the ddf rule

        isam_params = gtsam.ISAM2Params()
        isam_params.setRelinearizeThreshold(self.options.relinearize_threshold)
        isam_params.relinearizeSkip = self.options.relinearize_skip
        isam_params.setFactorization("QR")  # as swarm.run.optimum_solve: Cholesky failed on well-posed graphs
        self.isam = gtsam.ISAM2(isam_params)
        self.graph = gtsam.NonlinearFactorGraph()  # every factor so far (the marginal is taken on it)
        self.frames: list[Frame] = []  # every frame added (a checkpoint keeps them)
        self._used = 0  # frames already in the graph
        self.keyframes = 0  # keyframes in the graph after the start
        self._pose = self.start.copy()  # estimate of the latest keyframe
        self.landmarks: set[int] = set()
        self.last: Condensed | None = None
        self._last_keyframes = 0  # keyframes in the graph when ``last`` was made
        self._epochs = 0  # observation epochs added (the keyframes the graph will hold once flushed)
        self.failures = 0  # marginals GTSAM could not take (the last one was kept)
        prior = gtsam.PriorFactorPose2(pose_key(0, 0), pose2(self.start),
                                       gtsam.noiseModel.Diagonal.Sigmas(np.asarray(START_SIGMA, float)))
        values = gtsam.Values()
        values.insert(pose_key(0, 0), pose2(self.start))
        self._update([prior], values)

    def add(self, frame: Frame) -> None:
        """Keep ``frame`` (the next step's data)."""
        self.frames.append(frame)
        self._epochs += bool(frame.observed)

    def _update(self, factors: Sequence, values) -> None:
        import gtsam  # lazy: as __init__

        new = gtsam.NonlinearFactorGraph()
        for f in factors:
            new.add(f)
            self.graph.add(f)
        self.isam.update(new, values)

    def _flush(self) -> None:
        """Put the frames up to the last observation epoch into the graph: one iSAM2 update per
        ``options.isam_batch`` keyframes, each new keyframe guessed by odometry from the estimate of
        the one before (as ``swarm.run.optimum_solve``'s pass: a long dead-reckoned guess would
        leave iSAM2's few Gauss-Newton steps far from the optimum)."""
        pending = self.frames[self._used:]
        last = max((i for i, f in enumerate(pending) if f.observed), default=-1)
        if last < 0:
            return
        data = robot_data(RobotTrack("", self._pose, pending[: last + 1]), 0, self.motion, self.params.Q,
                          self.options.odometry_floor)
        rows = len(data.odometry.rows)
        for first in range(1, rows, self.options.isam_batch):
            self._add_keyframes(data, range(first, min(first + self.options.isam_batch, rows)))
        self._used += last + 1

    def _add_keyframes(self, data, ks: range) -> None:
        """Keyframes ``ks`` of segment ``data`` (row k follows the graph's latest keyframe by k): their
        odometry and observations, one iSAM2 update; refresh the latest pose's estimate."""
        import gtsam  # lazy: as __init__

        p, factors, values = self.params, [], gtsam.Values()
        br_noise = range_bearing_noise(p.sigma_r, p.sigma_b, self.options.huber_k)
        pose, base = self._pose, self.keyframes - (ks[0] - 1)  # key of segment row k: base + k
        for k in ks:
            a, b = pose_key(0, base + k - 1), pose_key(0, base + k)
            factors.append(gtsam.BetweenFactorPose2(a, b, pose2(data.odometry.delta[k - 1]),
                                                    gtsam.noiseModel.Gaussian.Covariance(data.odometry.cov[k - 1])))
            pose = compose(pose, data.odometry.delta[k - 1])  # the guess: odometry from the last estimate
            values.insert(b, pose2(pose))
            for (r, br), j in zip(data.z[k], data.ids[k]):
                if int(j) not in self.landmarks:
                    self.landmarks.add(int(j))
                    heading = pose[2] + br
                    values.insert(int(j), pose[:2] + r * np.array([np.cos(heading), np.sin(heading)]))
                factors.append(gtsam.BearingRangeFactor2D(b, int(j), gtsam.Rot2(float(br)), float(r), br_noise))
        self._update(factors, values)
        self.keyframes = base + ks[-1]
        q = self.isam.calculateEstimatePose2(pose_key(0, self.keyframes))
        self._pose = np.array([q.x(), q.y(), q.theta()])

    def latest(self) -> Condensed | None:
        """``exact()`` if the graph would hold ``REFRESH`` times the keyframes it held for ``last``, else
        ``last`` (the frames wait and go in then, ``options.isam_batch`` keyframes an iSAM2 update)."""
        if self.last is None or self._epochs >= REFRESH * self._last_keyframes:
            return self.exact()
        return self.last

    def exact(self) -> Condensed | None:
        """The joint marginal of every landmark mapped so far (None before the first): its mean
        (L, 2) [m] at iSAM2's estimate and its information (2L, 2L) [1/m^2], landmark by landmark."""
        import gtsam  # lazy: as __init__

        self._flush()
        if not self.landmarks:
            return None
        values = self.isam.calculateEstimate()
        ids = np.array(sorted(self.landmarks), dtype=np.int64)
        try:
            info = gtsam.Marginals(self.graph, values).jointMarginalInformation(
                gtsam.KeyVector([int(j) for j in ids])).fullMatrix()
        except RuntimeError:  # GTSAM's IndeterminateSystemException: keep the last marginal, count it
            self.failures += 1
            return self.last
        mean = np.array([values.atPoint2(int(j)) for j in ids]).reshape(-1, 2)
        self.last, self._last_keyframes = Condensed(ids, mean, 0.5 * (info + info.T)), self.keyframes
        return self.last

    def state_dict(self) -> dict:
        """The frames added, as arrays (``frames_to_arrays``: 4,500 frames in 5.5 ms and 0.34 MB, where
        pickling the Frame objects took 84 ms and 0.82 MB). A restored smoother solves them again:
        its marginals then agree with an uninterrupted one's to the solver's tolerance, not bit for bit."""
        return {"frames": frames_to_arrays(self.frames, self.frames[0].robot if self.frames else "")}

    def load_state_dict(self, d: dict) -> None:
        """Start again from the start prior and add ``d``'s frames."""
        self._reset()
        for f in arrays_to_frames(d["frames"]):
            self.add(f)
        self.exact()


def frames_to_arrays(frames: Sequence[Frame], robot: str) -> dict:
    """One robot's frames as arrays: step (F,), t, dt (F,) [s], control (F, 2), observed (F,), per frame
    the count (F,) of its observations, and all observations z (K, 2) [m, rad], ids (K,)."""
    z = [f.z for f in frames if len(f.ids)]
    ids = [f.ids for f in frames if len(f.ids)]
    return {"robot": robot, "step": np.array([f.step for f in frames], np.int64),
            "t": np.array([f.t for f in frames], float), "dt": np.array([f.dt for f in frames], float),
            "control": np.array([f.control for f in frames], float).reshape(-1, 2),
            "observed": np.array([f.observed for f in frames], bool),
            "count": np.array([len(f.ids) for f in frames], np.int64),
            "z": np.concatenate(z) if z else np.zeros((0, 2)),
            "ids": np.concatenate(ids).astype(np.int64) if ids else np.zeros(0, np.int64)}


def arrays_to_frames(a: dict) -> list[Frame]:
    """Inverse of ``frames_to_arrays``."""
    ends = np.cumsum(a["count"])
    return [Frame(a["robot"], int(a["step"][i]), float(a["t"][i]), float(a["dt"][i]), a["control"][i].copy(),
                  bool(a["observed"][i]), a["z"][ends[i] - a["count"][i]:ends[i]].copy(),
                  a["ids"][ends[i] - a["count"][i]:ends[i]].copy()) for i in range(len(a["step"]))]
