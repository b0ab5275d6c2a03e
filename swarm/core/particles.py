"""Particle set of FastSLAM 2.0 as a struct of arrays, and stratified resampling.

Particles: N; landmark slots: M (grown on demand, indexed by landmark id).
Resampling happens inside the compiled epoch (``swarm.core.kernel.epoch``), which copies the
kept particles into new arrays, so resampled particles never share memory; the stratified
selection is ``stratified_indices`` (compiled, callable from Python).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from swarm.core.gauss import EPS

__all__ = ["EpochDraws", "ParticleSet", "draw_epoch", "ensure_capacity", "init_particles", "neff",
           "stratified_indices"]


@dataclass(frozen=True)
class ParticleSet:
    """pose (N, 3) [m, m, rad]; pose_cov (N, 3, 3) proposal covariance accumulated since the
    last sample; logw (N,) normalised log-weights; lm_mean (N, M, 2) [m]; lm_cov (N, M, 2, 2)
    [m^2]; seen (M,) mask of mapped landmarks; first_seen (M,) step of first observation (-1);
    held (N, A, 3) each particle's pose [m, m, rad] at the A robot sightings awaiting their peer's
    track (``swarm.core.sightings``; resampled with the particles), None while none is kept."""

    pose: np.ndarray
    pose_cov: np.ndarray
    logw: np.ndarray
    lm_mean: np.ndarray
    lm_cov: np.ndarray
    seen: np.ndarray
    first_seen: np.ndarray
    held: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of particles N."""
        return self.pose.shape[0]

    def weights(self) -> np.ndarray:
        """Normalised particle weights (N,)."""
        w = np.exp(self.logw - self.logw.max())
        return w / w.sum()


@dataclass(frozen=True)
class EpochDraws:
    """Random numbers one observation epoch consumes: proposal (N, 3) standard normals,
    resample (N,) uniforms on [0, 1) for stratified resampling."""

    proposal: np.ndarray
    resample: np.ndarray


def draw_epoch(rng: np.random.Generator, n: int) -> EpochDraws:
    """Draw the random numbers of one epoch for ``n`` particles (always in this order)."""
    return EpochDraws(rng.standard_normal((n, 3)), rng.random(n))


def init_particles(n: int, start: np.ndarray, capacity: int = 0) -> ParticleSet:
    """N identical particles at ``start`` (3,) with room for ``capacity`` landmarks."""
    return ParticleSet(
        pose=np.tile(np.asarray(start, dtype=float), (n, 1)),
        pose_cov=np.tile(EPS * np.eye(3), (n, 1, 1)),
        logw=np.full(n, -np.log(n)),
        lm_mean=np.zeros((n, capacity, 2)),
        lm_cov=np.tile(np.eye(2), (n, capacity, 1, 1)),
        seen=np.zeros(capacity, dtype=bool),
        first_seen=np.full(capacity, -1, dtype=np.int64),
    )


def ensure_capacity(ps: ParticleSet, m: int) -> ParticleSet:
    """Grow the landmark arrays so ids < ``m`` fit (doubling); returns ``ps`` if they already do."""
    have = ps.seen.shape[0]
    if m <= have:
        return ps
    new = max(m, 2 * have)
    n, extra = ps.n, new - have
    return replace(
        ps,
        lm_mean=np.concatenate([ps.lm_mean, np.zeros((n, extra, 2))], axis=1),
        lm_cov=np.concatenate([ps.lm_cov, np.tile(np.eye(2), (n, extra, 1, 1))], axis=1),
        seen=np.concatenate([ps.seen, np.zeros(extra, dtype=bool)]),
        first_seen=np.concatenate([ps.first_seen, np.full(extra, -1, dtype=np.int64)]),
    )


def neff(ps: ParticleSet) -> float:
    """Effective sample size 1 / sum(w^2) of the normalised weights."""
    w = ps.weights()
    return float(1.0 / np.sum(w * w))


def stratified_indices(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Stratified resampling: keep (N,) int64 for normalised weights w (N,) and u (N,) on [0, 1)
    (``swarm.core.kernel_algebra.stratified_indices``, compiled; numba loads on the first call)."""
    from swarm.core.kernel_algebra import stratified_indices as compiled  # noqa: PLC0415  lazy: numba ~0.4 s, not at cslam start-up

    return compiled(np.ascontiguousarray(w, dtype=float), np.ascontiguousarray(u, dtype=float))
