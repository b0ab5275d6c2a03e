"""Robot sightings: a robot's range-bearing measurements of its peers, as cooperative constraints.

When robot a measures peer b at time t (``Frame.robots_seen``: MRCLAM's robot barcodes, or the
simulated world's robots in view), every particle i of a keeps its pose x_i(t) (``ParticleSet.held``,
resampled with the particles: a FastSLAM particle is a path hypothesis, so a measurement of its
past pose may weigh it). b's next
round summary carries its track (``Track``: its mean position and its particles' position
covariance at each frame). At a's next fusion round each waiting sighting that b's track covers
reweights a's particles by the measurement's likelihood at their past poses,

    z ~ N(h(x_i, p_b), S_i),  h = (|p_b - x_i|, atan2(dy, dx) - phi_i)      (range-bearing, eq. 4)
    S_i = H_i P_b H_i^T + R,  H_i = dh / dp_b,  P_b = track cov + sigma_floor^2 I
    log w_i += -1/2 nu_i^T S_i^-1 nu_i - 1/2 log det S_i

then resamples (stratified) when Neff < neff_ratio N. The floor stands for what b's overconfident
filter covariance leaves out. Nothing of a's data comes back to it this way unless b folded it in
(feedback, or b's own sightings of a): the floor is also the margin for that, not an exact account.
A sighting is left out (counted) when peer trust excluded its peer (a suspect's track still
has to meet the gate), when b's track has no frame within ``max_gap_s`` before t, when the
particles' weighted median Mahalanobis distance exceeds ``gate`` (b's track is not where a sees
it), or when it waited longer than ``max_wait_s``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from swarm.core.frames import Frame
from swarm.core.fusion.types import Track
from swarm.core.geometry import wrap_angle
from swarm.core.particles import ParticleSet, neff, stratified_indices

OUTCOMES = ("held", "applied", "excluded", "untracked", "gated", "expired")


@dataclass(frozen=True)
class SightingParams:
    """sigma_floor [m] added to the peer's position sd; gate : chi-square bound on the weighted
    median innovation (2 dof); max_gap_s [s] : the peer's track frame must be this close before t;
    max_wait_s [s] : a sighting waits this long for its peer's track."""

    sigma_floor: float = 0.2
    gate: float = 30.0
    max_gap_s: float = 0.25
    max_wait_s: float = 10.0


@dataclass
class Waiting:
    """A sighting awaiting its peer's track: time t [s], peer, z (2,) range [m] / bearing [rad],
    slot : its column of ``ParticleSet.held``."""

    t: float
    peer: str
    z: np.ndarray
    slot: int


def position_spread(w: np.ndarray, pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(2, 2) weighted covariance sum_i w_i d_i d_i^T [m^2] of the particles' positions pose (N, 3)
    about xy (2,), d_i = pose_i[:2] - xy; w (N,) normalised (``kernel.position_cov``, compiled)."""
    from swarm.core import kernel  # noqa: PLC0415  lazy: numba, as in fastslam2.predict

    return kernel.position_cov(w, pose, np.ascontiguousarray(xy[:2], dtype=float))


def sighting_loglik(held: np.ndarray, p_b: np.ndarray, P_b: np.ndarray, z: np.ndarray, R: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per particle: log N(z; h(x_i, p_b), H_i P_b H_i^T + R) (N,) and the Mahalanobis distance (N,).

    held (N, 3) the observer's poses [m, m, rad]; p_b (2,) [m], P_b (2, 2) [m^2] the peer's position;
    z (2,) range [m], bearing [rad]; R (2, 2) the sensor noise."""
    dx = p_b[None] - held[:, :2]
    q = np.sum(dx * dx, axis=1)
    r = np.sqrt(q)
    zhat = np.stack([r, wrap_angle(np.arctan2(dx[:, 1], dx[:, 0]) - held[:, 2])], axis=1)  # eq. 4
    H = np.empty((len(r), 2, 2))
    H[:, 0, 0], H[:, 0, 1] = dx[:, 0] / r, dx[:, 1] / r  # d range / d p_b
    H[:, 1, 0], H[:, 1, 1] = -dx[:, 1] / q, dx[:, 0] / q  # d bearing / d p_b
    S = H @ P_b @ np.swapaxes(H, 1, 2) + R
    nu = z[None] - zhat
    nu[:, 1] = wrap_angle(nu[:, 1])
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    m2 = (S[:, 1, 1] * nu[:, 0] ** 2 - 2 * S[:, 0, 1] * nu[:, 0] * nu[:, 1] + S[:, 0, 0] * nu[:, 1] ** 2) / det
    return -0.5 * m2 - 0.5 * np.log(det), m2


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """The smallest x_i with weight sum(w[x <= x_i]) >= 1/2; x, w (N,), w normalised."""
    order = np.argsort(x)
    return float(x[order][np.searchsorted(np.cumsum(w[order]), 0.5)])


def resampled(ps: ParticleSet, keep: np.ndarray) -> ParticleSet:
    """The particle set of ancestors keep (N,), equal weights (the held poses follow)."""
    n = ps.n
    return replace(ps, pose=ps.pose[keep], pose_cov=ps.pose_cov[keep], logw=np.full(n, -np.log(n)),
                   lm_mean=ps.lm_mean[keep], lm_cov=ps.lm_cov[keep],
                   held=None if ps.held is None else ps.held[keep])


@dataclass
class Sightings:
    """A robot's waiting sightings and its peers' tracks (see the module docstring)."""

    params: SightingParams = field(default_factory=SightingParams)
    waiting: list[Waiting] = field(default_factory=list)
    tracks: dict[str, Track] = field(default_factory=dict)
    free: list[int] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))

    def hold(self, ps: ParticleSet, frame: Frame) -> ParticleSet:
        """Keep every particle's pose for each robot sighting of ``frame`` (after its step)."""
        for peer, z in zip(frame.robots_seen, frame.z_robots):
            ps = self._grown(ps)
            slot = self.free.pop()
            ps.held[:, slot] = ps.pose
            self.waiting.append(Waiting(float(frame.t), peer, np.array(z, dtype=float), slot))
            self.counts["held"] += 1
        return ps

    def _grown(self, ps: ParticleSet) -> ParticleSet:
        """ps with a free column of ``held`` (doubling)."""
        if self.free:
            return ps
        have = 0 if ps.held is None else ps.held.shape[1]
        extra = max(4, have)
        held = np.zeros((ps.n, have + extra, 3))
        if have:
            held[:, :have] = ps.held
        self.free = list(range(have + extra - 1, have - 1, -1))
        return replace(ps, held=held)

    def take_track(self, peer: str, track: Track) -> None:
        """Append the frames of a peer's track newer than the ones held; older ones are kept for
        ``max_wait_s`` before the newest, or as far back as a waiting sighting needs them."""
        old = self.tracks.get(peer)
        if old is not None and len(old.t):
            new = track.t > old.t[-1]
            newest = track.t[-1] if len(track.t) else old.t[-1]
            need = min([s.t for s in self.waiting if s.peer == peer] + [newest - self.params.max_wait_s])
            keep = old.t >= need - self.params.max_gap_s
            track = Track(np.concatenate([old.t[keep], track.t[new]]), np.concatenate([old.xy[keep], track.xy[new]]),
                          np.concatenate([old.cov[keep], track.cov[new]]))
        self.tracks[peer] = track

    def apply(self, ps: ParticleSet, now: float, trusted: Callable[[str], bool], R: Callable[[np.ndarray], np.ndarray],
              neff_ratio: float, rng: np.random.Generator) -> ParticleSet:
        """Weigh ps by every waiting sighting its peer's track now covers, in time order; ``now``
        [s] the robot's time; R(z) the (2, 2) sensor noise of z. Returns the new particle set."""
        still = []
        for s in self.waiting:
            outcome, ps = self._one(ps, s, now, trusted, R, neff_ratio, rng)
            if outcome is None:
                still.append(s)
                continue
            self.counts[outcome] += 1
            self.free.append(s.slot)
        self.waiting = still
        return ps

    def _one(self, ps, s: Waiting, now: float, trusted, R, neff_ratio: float, rng) -> tuple[str | None, ParticleSet]:
        tr = self.tracks.get(s.peer)
        if tr is None or not len(tr.t) or tr.t[-1] < s.t:
            return ("expired" if now - s.t > self.params.max_wait_s else None), ps
        j = int(np.searchsorted(tr.t, s.t, side="right")) - 1
        if j < 0 or s.t - tr.t[j] > self.params.max_gap_s:
            return "untracked", ps
        if not trusted(s.peer):
            return "excluded", ps
        P_b = tr.cov[j] + self.params.sigma_floor ** 2 * np.eye(2)
        ll, m2 = sighting_loglik(ps.held[:, s.slot], tr.xy[j], P_b, s.z, R(s.z))
        w = ps.weights()
        if weighted_median(m2, w) > self.params.gate:
            return "gated", ps
        logw = ps.logw + ll
        logw = logw - (logw.max() + np.log(np.sum(np.exp(logw - logw.max()))))  # normalised log-weights
        ps = replace(ps, logw=logw)
        if neff(ps) < neff_ratio * ps.n:
            ps = resampled(ps, stratified_indices(ps.weights(), rng.random(ps.n)))
        return "applied", ps

    def state_dict(self) -> dict:
        """The waiting sightings, the peers' tracks, the free slots and the counts (a checkpoint)."""
        return {"waiting": [(s.t, s.peer, s.z, s.slot) for s in self.waiting],
                "tracks": {p: (t.t, t.xy, t.cov) for p, t in self.tracks.items()},
                "free": list(self.free), "counts": dict(self.counts)}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        self.waiting = [Waiting(t, p, z, k) for t, p, z, k in d["waiting"]]
        self.tracks = {p: Track(*a) for p, a in d["tracks"].items()}
        self.free, self.counts = list(d["free"]), dict(d["counts"])
