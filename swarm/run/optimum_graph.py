"""GTSAM factors of the batch optimum: keys, priors, odometry, range-bearing; factor errors.

The graph's inputs come from the pure core (``swarm.core.optimum``); GTSAM lives here, out
of the core (numpy and scipy only), and is imported inside each function (start-up time:
``cslam status`` and friends never load it).  A factor's ``error`` is GTSAM's
0.5 ||whitened residual||^2, so at the true values it averages dof / 2 when the noise
model is right.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from swarm.core.motion import MotionModel
from swarm.core.optimum import ODOMETRY_FLOOR, RobotData, RobotTrack, robot_data

START_SIGMA = (1e-3, 1e-3, 1e-3)  # prior on each start pose [m, m, rad]: the filters know it
FREE_START_SIGMA = (1e3, 1e3, 1e2)  # unknown starts: far too loose to matter beside the data


@dataclass(frozen=True)
class SolveOptions:
    """Graph and solver settings.

    start_sigma : (3,) prior sigmas on the start poses [m, m, rad].
    anchor : None (known starts: every robot's start has the ``start_sigma`` prior) or the one
        robot whose start is known (unknown starts, as ``--unknown-starts`` evaluates a robot's
        fused map through its own true start); the others' starts get ``FREE_START_SIGMA``.
    odometry_floor : (3,) sigmas [m, m, rad] added to every odometry factor (a one-step
        interval's covariance has rank 2).
    huber_k : None for the Gaussian MAP; else a Huber kernel with this threshold [whitened
        units] on the range-bearing factors (heavy-tailed real sensors).
    isam_batch : keyframes (over all robots, in time order) per iSAM2 update.
    relinearize_threshold, relinearize_skip : iSAM2's (max tangent-space change that triggers
        relinearisation [m / rad]; updates between relinearisation checks).
    relative_tol, absolute_tol : Levenberg-Marquardt stopping tolerances on the graph error.
    max_iterations : LM iteration cap.  marginals : compute landmark marginal covariances.
    sightings : also the robots' measurements of each other, one range-bearing factor between the
        two poses each (``swarm.core.optimum.sighting_links``; noise and kernel as the landmarks').
    """

    start_sigma: tuple[float, float, float] = START_SIGMA
    anchor: str | None = None
    odometry_floor: tuple[float, float, float] = ODOMETRY_FLOOR
    huber_k: float | None = None
    isam_batch: int = 50
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    relative_tol: float = 1e-10
    absolute_tol: float = 1e-10
    max_iterations: int = 100
    marginals: bool = True
    sightings: bool = False


def pose_key(index: int, k: int) -> int:
    """GTSAM key of keyframe k of robot ``index`` (landmark keys are the ids, below 2^32)."""
    return ((index + 1) << 32) | k


def pose2(p: np.ndarray):
    """gtsam.Pose2 of a pose (3,)."""
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def range_bearing_noise(sigma_r: float, sigma_b: float, huber_k: float | None):
    """GTSAM noise model of one observation, ordered (bearing, range); Huber-robust if huber_k."""
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_b, sigma_r]))
    if huber_k is None:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)


def keyframe_factors(data: RobotData, k: int, sigma_r: float, sigma_b: float,
                     options: SolveOptions = SolveOptions()) -> tuple[list, list]:
    """(pose factors, range-bearing factors) that keyframe k of ``data`` brings.

    k = 0: a PriorFactorPose2 on the start (loose for a robot other than ``options.anchor``);
    k > 0: the BetweenFactorPose2 from k - 1 with the tangent-space covariance.  One
    BearingRangeFactor2D per observation, noise (sigma_b, sigma_r).
    """
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    key = pose_key(data.index, k)
    if k == 0:
        known = options.anchor in (None, data.track.robot)
        sigma = options.start_sigma if known else FREE_START_SIGMA
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigma, float))
        pose = [gtsam.PriorFactorPose2(key, pose2(data.track.start), noise)]
    else:
        noise = gtsam.noiseModel.Gaussian.Covariance(data.odometry.cov[k - 1])
        pose = [gtsam.BetweenFactorPose2(pose_key(data.index, k - 1), key,
                                         pose2(data.odometry.delta[k - 1]), noise)]
    br_noise = range_bearing_noise(sigma_r, sigma_b, options.huber_k)
    br = [gtsam.BearingRangeFactor2D(key, int(j), gtsam.Rot2(float(zb)), float(zr), br_noise)
          for (zr, zb), j in zip(data.z[k], data.ids[k])]
    return pose, br


def sighting_factor(key_a: int, key_b: int, z: np.ndarray, sigma_r: float, sigma_b: float,
                    options: SolveOptions = SolveOptions()):
    """BearingRangeFactorPose2: pose ``key_a`` measured pose ``key_b``'s position at z (2,) range [m],
    bearing [rad], noise (sigma_b, sigma_r) (Huber as ``options``)."""
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    return gtsam.BearingRangeFactorPose2(key_a, key_b, gtsam.Rot2(float(z[1])), float(z[0]),
                                         range_bearing_noise(sigma_r, sigma_b, options.huber_k))


@dataclass(frozen=True)
class FactorErrors:
    """GTSAM errors 0.5 ||whitened residual||^2 of every factor, by kind.

    prior : (R,); odometry : (sum K,) 3 dof each; range_bearing : (M,) 2 dof each.
    """

    prior: np.ndarray
    odometry: np.ndarray
    range_bearing: np.ndarray


def factor_errors(tracks: Sequence[RobotTrack], motion: MotionModel, Q: np.ndarray, sigma_r: float,
                  sigma_b: float, poses: Sequence[np.ndarray], landmarks: np.ndarray,
                  options: SolveOptions = SolveOptions()) -> FactorErrors:
    """Errors of the batch graph's factors at given values.

    poses : per track (K_r + 1, 3) keyframe poses (``keyframe_rows`` of its frames);
    landmarks : (M, 2) positions indexed by id [m]; Q : (2, 2); sigma_r [m], sigma_b [rad].
    """
    import gtsam  # lazy: gtsam ~0.2 s, needed by --optimum only

    values = gtsam.Values()
    out: dict[str, list[float]] = {"prior": [], "odometry": [], "range_bearing": []}
    seen: set[int] = set()
    for i, track in enumerate(tracks):
        data = robot_data(track, i, motion, Q, options.odometry_floor)
        for k in range(len(data.odometry.rows)):
            values.insert(pose_key(i, k), pose2(poses[i][k]))
            for j in data.ids[k]:
                if int(j) not in seen:
                    seen.add(int(j))
                    values.insert(int(j), np.asarray(landmarks[int(j)], float))
            pose, br = keyframe_factors(data, k, sigma_r, sigma_b, options)
            out["prior" if k == 0 else "odometry"] += [f.error(values) for f in pose]
            out["range_bearing"] += [f.error(values) for f in br]
    return FactorErrors(*(np.asarray(out[name]) for name in ("prior", "odometry", "range_bearing")))
