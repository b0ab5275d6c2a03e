"""A robot's FastSLAM 2.0 filter: a thin stateful wrapper around the functional core."""
from __future__ import annotations

import copy
from dataclasses import dataclass, fields

import numpy as np

from swarm.core.frames import Frame
from swarm.core.params import Params
from swarm.core import fastslam2
from swarm.core import rangebearing as rb
from swarm.core.fusion.types import RobotMap
from swarm.core.motion import BicycleModel, MotionModel
from swarm.core.particles import ParticleSet, draw_epoch, init_particles, neff


@dataclass(frozen=True)
class LocalMap:
    """Particle-weighted landmark estimates (paper eq. 15).

    ids : (L,) landmark ids; xy : (L, 2) [m]; cov : (L, 2, 2) [m^2] covariance of the
    particle mixture (spread of the particle means + mean of their covariances);
    first_seen : (L,) step of first observation.
    """

    ids: np.ndarray
    xy: np.ndarray
    cov: np.ndarray
    first_seen: np.ndarray


class FastSLAM2:
    """One robot's filter.  ``rng`` is the only source of randomness; ``motion`` the vehicle model."""

    def __init__(self, params: Params, start: np.ndarray, rng: np.random.Generator,
                 motion: MotionModel | None = None, capacity: int = 0):
        self.params = params
        self.motion = motion if motion is not None else BicycleModel(params.wheelbase)
        self.rng = rng
        self.state: ParticleSet = init_particles(params.particles, start, capacity)
        self.step_count = 0
        self.duplicates_dropped = 0
        self.gated = 0  # observations of mapped landmarks rejected by the chi-square gate
        self.deferred = 0  # observations of new landmarks left unmapped while the robot was lost
        self.lost_since: float | None = None  # time [s] the current spell of deferring began
        self._Q = params.Q
        self._w = self.state.weights()  # weights change only at observation epochs

    def step(self, frame: Frame) -> None:
        """Predict with the frame's control; on an observation epoch, update with its landmarks."""
        self.state = fastslam2.predict(self.state, frame.control, frame.dt, self.motion, self._Q)
        self.step_count = frame.step
        if frame.observed and len(frame.ids):
            ids, first = np.unique(frame.ids, return_index=True)
            self.duplicates_dropped += len(frame.ids) - len(ids)
            order = np.sort(first)  # keep the sensor's order for the sequential proposal
            z, ids = self._deferred(*self._gated(frame.z[order], frame.ids[order]), frame.t)
            if len(ids):
                draws = draw_epoch(self.rng, self.state.n)
                R = rb.observation_cov(z, self.params.sigma_r, self.params.sigma_b, self.params.range_ref)
                self.state = fastslam2.observe(self.state, z, ids, frame.step, R, self.params.neff_ratio, draws)
                self._w = self.state.weights()

    def _gated(self, z: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """z (K, 2), ids (K,) without the observations of mapped landmarks that fail the gate."""
        chi2 = self.params.gate_chi2
        known = ids < self.state.seen.shape[0]
        known[known] = self.state.seen[ids[known]]
        if chi2 <= 0 or not known.any():
            return z, ids
        R = rb.observation_cov(z[known], self.params.sigma_r, self.params.sigma_b, self.params.range_ref)
        keep = np.ones(len(ids), dtype=bool)
        keep[known] = fastslam2.gate(self.state, z[known], ids[known], R, chi2)
        self.gated += int((~keep).sum())
        return z[keep], ids[keep]

    def _deferred(self, z: np.ndarray, ids: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """z (K, 2), ids (K,) without the observations of new landmarks while the robot is lost --
        the bearings to its mapped landmarks uncertain by more than ``init_bearing_sd``
        (``fastslam2.bearing_sd``) -- for at most ``init_wait`` [s] of time t: delayed
        initialisation, a landmark first seen while lost would be mapped rotated against the map,
        and waiting gives the robot the chance to find a mapped landmark first."""
        limit, seen = self.params.init_bearing_sd, self.state.seen
        new = ids >= seen.shape[0]
        new[~new] = ~seen[ids[~new]]
        if limit <= 0 or not new.any():
            return z, ids
        if fastslam2.bearing_sd(self.state) <= limit:
            self.lost_since = None
            return z, ids
        self.lost_since = t if self.lost_since is None else self.lost_since
        if t - self.lost_since >= self.params.init_wait:
            return z, ids
        self.deferred += int(new.sum())
        return z[~new], ids[~new]

    def state_dict(self) -> dict:
        """The particle arrays, the rng's state and the counters (for a checkpoint)."""
        return {"state": {fl.name: getattr(self.state, fl.name) for fl in fields(self.state)},
                "rng": copy.deepcopy(self.rng.bit_generator.state), "step_count": self.step_count,
                "duplicates_dropped": self.duplicates_dropped, "gated": self.gated, "deferred": self.deferred,
                "lost_since": self.lost_since, "w": self._w}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``: the filter goes on exactly where it was."""
        self.state = ParticleSet(**d["state"])
        self.rng.bit_generator.state = d["rng"]
        self.step_count, self.duplicates_dropped, self._w = d["step_count"], d["duplicates_dropped"], d["w"]
        self.gated, self.deferred, self.lost_since = d.get("gated", 0), d.get("deferred", 0), d.get("lost_since")

    @property
    def weights(self) -> np.ndarray:
        """The normalised particle weights (N,) (cached: they change only at observation epochs)."""
        return self._w

    def replace_state(self, ps: ParticleSet) -> None:
        """Take a particle set made outside the filter's step (robot sightings); weights refreshed."""
        self.state, self._w = ps, ps.weights()

    def neff(self) -> float:
        """Effective sample size of the current weights."""
        return neff(self.state)

    def pose_estimate(self) -> np.ndarray:
        """Weighted mean pose (3,): mean x, y [m]; circular mean heading [rad] (``kernel.pose_mean``)."""
        from swarm.core import kernel  # noqa: PLC0415  lazy: numba, as in fastslam2.predict

        return kernel.pose_mean(self._w, self.state.pose)

    def local_map(self) -> LocalMap:
        """Landmark estimates of every mapped landmark (eq. 15) with mixture covariances."""
        s = self.state
        ids = np.flatnonzero(s.seen)
        w = s.weights()
        means = s.lm_mean[:, ids]  # (N, L, 2)
        xy = np.einsum("n,nlk->lk", w, means)
        dev = means - xy[None]
        spread = np.einsum("n,nli,nlj->lij", w, dev, dev)
        cov = spread + np.einsum("n,nlij->lij", w, s.lm_cov[:, ids])
        return LocalMap(ids, xy, cov, s.first_seen[ids].copy())

    def summary(self, robot: str) -> RobotMap:
        """The particle summary this robot publishes (float32 positions, as on the wire).

        positions (L, N, 2) per-particle landmark means; covariances (L, 2, 2) the
        particle-weighted mean of the per-particle covariances.
        """
        s = self.state
        ids = np.flatnonzero(s.seen)
        w = s.weights()
        positions = np.ascontiguousarray(s.lm_mean[:, ids].transpose(1, 0, 2), dtype=np.float32)
        cov = np.einsum("n,nlij->lij", w, s.lm_cov[:, ids]).astype(np.float32)
        return RobotMap(robot, w, ids, positions, cov, s.first_seen[ids].copy())
