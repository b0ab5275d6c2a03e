"""Inputs and outputs of map fusion: one robot's landmark particle summary, the fused map.

A ``RobotMap`` is what a robot publishes: for each of its L landmarks the landmark's
position in every one of its N particles (FastSLAM keeps one EKF per landmark per
particle), the particle weights, the particle-weighted mean landmark covariance and the
step at which the robot first observed the landmark (TMP-CSLAM's time stamp). Robots may
have different N. Units: metres, steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Condensed:
    """What a robot's own data says about its landmarks (the ``ddf`` rule's input).

    ids : (L,) int64 landmark ids, sorted, unique; mean : (L, 2) [m]; info : (2L, 2L) the
    information matrix [1/m^2] of their joint Gaussian marginal, landmark by landmark
    ((x, y) of ids[0] first), symmetric. Made by ``swarm.run.condense.SoloSmoother``.
    """

    ids: np.ndarray
    mean: np.ndarray
    info: np.ndarray

    def __post_init__(self) -> None:
        """Check that the shapes agree."""
        ell = len(self.ids)
        if self.mean.shape != (ell, 2) or self.info.shape != (2 * ell, 2 * ell):
            raise ValueError(f"condensed marginal: mean {self.mean.shape} / info {self.info.shape} "
                             f"do not match L={ell}")


@dataclass(frozen=True)
class Track:
    """Where a robot's filter put itself since its last round's summary (robot sightings' input).

    t : (T,) frame times [s], strictly increasing; xy : (T, 2) the weighted mean position [m];
    cov : (T, 2, 2) the particles' weighted position covariance [m^2] (``swarm.core.sightings``).
    """

    t: np.ndarray
    xy: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        """Check that the shapes agree."""
        n = len(self.t)
        if self.t.shape != (n,) or self.xy.shape != (n, 2) or self.cov.shape != (n, 2, 2):
            raise ValueError(f"track: t {self.t.shape} / xy {self.xy.shape} / cov {self.cov.shape} do not agree")


@dataclass(frozen=True)
class RobotMap:
    """One robot's landmark particle summary, as published on the wire.

    robot : robot name.
    weights : (N,) particle weights, normalised (sum 1).
    ids : (L,) int64 landmark ids, sorted, unique.
    positions : (L, N, 2) per-particle landmark positions [m] (float32 or float64).
    covariances : (L, 2, 2) particle-weighted mean of the per-particle covariances [m^2].
    first_seen : (L,) int64 step at which this robot first observed each landmark.
    condensed : its own data's marginal over its landmarks (``Condensed``; the ``ddf`` rule),
        None when the run does not fuse with ddf.
    track : its poses since its last round (``Track``; robot sightings), None without them.
    """

    robot: str
    weights: np.ndarray
    ids: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray
    first_seen: np.ndarray
    condensed: Condensed | None = None
    track: Track | None = None

    def __post_init__(self) -> None:
        """Coerce ids/first_seen to int64 and check that the shapes agree."""
        for name in ("ids", "first_seen"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.int64))
        for name in ("weights", "positions", "covariances"):
            object.__setattr__(self, name, np.asarray(getattr(self, name)))
        n, ell = self.weights.shape[0], self.ids.shape[0]
        if self.weights.shape != (n,) or n == 0:
            raise ValueError(f"{self.robot}: weights must be (N,) with N >= 1")
        if self.positions.shape != (ell, n, 2):
            raise ValueError(f"{self.robot}: positions {self.positions.shape} != {(ell, n, 2)}")
        if self.covariances.shape != (ell, 2, 2) or self.first_seen.shape != (ell,):
            raise ValueError(f"{self.robot}: covariances/first_seen do not match L={ell}")
        if ell > 1 and np.any(np.diff(self.ids) <= 0):
            raise ValueError(f"{self.robot}: ids must be sorted and unique")

    @property
    def n_particles(self) -> int:
        """N, the number of particles."""
        return int(self.weights.shape[0])


@dataclass(frozen=True)
class FusedMap:
    """The result of one fusion round.

    ids : (L,) union of the robots' landmark ids, sorted.
    positions : (L, 2) fused landmark estimates [m].
    robots : (C,) names of the round's robots, sorted (a robot a rule left out, e.g. by peer
        trust, has weight 0: ``widened``).
    weights : (L, C) per-landmark robot weights (0 where a robot did not see the
        landmark; rows sum to 1).
    iterations : (L,) Weiszfeld iterations used (summed over the reweighting
        iterations; 0 where no median was needed).
    """

    ids: np.ndarray
    positions: np.ndarray
    robots: tuple[str, ...]
    weights: np.ndarray
    iterations: np.ndarray


def widened(f: FusedMap, robots: tuple[str, ...]) -> FusedMap:
    """``f`` naming every robot of ``robots`` (sorted, a superset of f.robots), weight 0 for the
    ones that took no part: a robot's fused maps of one round then share one robot list."""
    w = np.zeros((len(f.ids), len(robots)))
    w[:, [robots.index(r) for r in f.robots]] = f.weights
    return FusedMap(f.ids, f.positions, robots, w, f.iterations)


@dataclass(frozen=True)
class FusionParams:
    """Parameters of the fusion rules (all rules take the same object). How each default was
    chosen, with the measurements: docs/design.md section 5.

    R : MP/TMP reweighting iterations (paper steps 4-6, "a limited iteration step R"; the
        paper gives no value); each costs one batched median. R = 0 means "initial weights
        only" (MP: 1/|C|, eq. 10; TMP: eqs. 17-19), no median.
    a : TMP divergence per step [1/step] (eq. 17; the paper gives no value). Steps are the
        filter's control steps (dt = 0.025 s): rescale a if ``first_seen`` counts something else.
    tol : Weiszfeld stopping tolerance [m] (step length); max_iter : its cap.
    newton : Newton-accelerated Weiszfeld (``swarm.core.fusion.median``); False = plain Weiszfeld.
    warm_start : start each reweighting iteration's median from the previous median
        instead of the weighted mean (same answer within tol, fewer iterations).
    distance_floor : guard on D [m] (a robot whose particles all sit on O).
    k : robust rule's cut-off (>= 1), in units of the other robots' median distance to
        their medoid (leave-one-out, ``baselines.robust_keep``).
    scale_floor : robust rule's floor on that scale [m]: a robot is cut only if it is farther
        than k * max(s, scale_floor) from the others' centre (honest maps drift apart by up
        to ~1 m without loop closure).
    sigma0, drift : robust rule's error model of a robot's local estimate, sigma_c =
        sigma0 + drift * t_c [m; m/step] with t_c its first-observation step (FastSLAM's
        landmark error grows with it: the paper's Table 1). The kept robots are averaged
        with inverse-variance weights 1 / sigma_c^2.
    """

    R: int = 5
    a: float = 1e-3
    tol: float = 1e-4
    max_iter: int = 100
    newton: bool = True
    warm_start: bool = True
    distance_floor: float = 1e-9
    k: float = 3.0
    scale_floor: float = 1.0
    sigma0: float = 0.1
    drift: float = 5e-4

    def __post_init__(self) -> None:
        """Reject meaningless values early."""
        if (self.R < 0 or self.max_iter < 1 or self.tol <= 0 or self.k < 1 or self.sigma0 <= 0
                or self.drift < 0 or self.scale_floor < 0):
            raise ValueError(f"invalid fusion parameters: {self}")


def normalised_weights(m: RobotMap) -> np.ndarray:
    """The particle weights w (N,) of ``m`` as float64, renormalised to sum 1."""
    w = np.asarray(m.weights, dtype=float)
    total = w.sum()
    if not total > 0:
        raise ValueError(f"{m.robot}: particle weights sum to {total}")
    return w / total


def local_estimates(m: RobotMap) -> np.ndarray:
    """Local estimates z_c = sum_i w_i z_i (paper eq. 15), (L, 2) [m]."""
    return normalised_weights(m) @ m.positions.astype(float)  # eq. 15, (N,) @ (L, N, 2)


def cloud_spread(positions: np.ndarray, local: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted RMS distance sqrt(sum_i w_i |z_i - z_c|^2) of each landmark's particles, (L,) [m].

    positions : (L, N, 2) float64 [m]; local : (L, 2) z_c = w @ positions (eq. 15) [m];
    w : (N,) normalised particle weights.
    """
    dx, dy = positions[..., 0] - local[:, :1], positions[..., 1] - local[:, 1:]  # z_i - z_c
    return np.sqrt((np.square(dx) + np.square(dy)) @ w)  # |z_i - z_c|^2 summed with weights w_i


def _deviations(m: RobotMap) -> np.ndarray:
    """Particle positions relative to the local estimates, (L, N, 2) [m]."""
    positions = m.positions.astype(float)
    return positions - (normalised_weights(m) @ positions)[:, None, :]


def spread_covariances(m: RobotMap) -> np.ndarray:
    """Particle-weighted covariance of each landmark's particle cloud, (L, 2, 2) [m^2].

    sum_i w_i (z_i - z_c)(z_i - z_c)^T around the local estimate z_c (eq. 15).
    """
    dev = _deviations(m)
    return (dev.transpose(0, 2, 1) * normalised_weights(m)) @ dev


def particle_spread(m: RobotMap) -> np.ndarray:
    """Weighted RMS distance of each landmark's particles to their mean, (L,) [m].

    sqrt(sum_i w_i |z_i - z_c|^2) = sqrt(trace of ``spread_covariances``).
    """
    w, positions = normalised_weights(m), m.positions.astype(float)
    return cloud_spread(positions, w @ positions, w)  # eq. 15 for z_c
