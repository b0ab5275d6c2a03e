"""A robot's part in robot sightings (``swarm.core.sightings``) as ``RobotCore`` runs it: its own
track for its peers (``TrackLog``), and, when it fuses, its waiting sightings, weighed at its rounds."""
from __future__ import annotations

from typing import Mapping

import numpy as np

from swarm.core import rangebearing as rb
from swarm.core.filter import FastSLAM2
from swarm.core.frames import Frame
from swarm.core.fusion.trust import TrustState
from swarm.core.fusion.types import Track
from swarm.core.sightings import SightingParams, Sightings, position_spread


class TrackLog:
    """The robot's own track since its last round summary (``Track``), frame by frame."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, np.ndarray, np.ndarray]] = []

    def add(self, t: float, xy: np.ndarray, cov: np.ndarray) -> None:
        """One frame: time t [s], mean position xy (2,) [m], position covariance cov (2, 2) [m^2]."""
        if not self.rows or t > self.rows[-1][0]:
            self.rows.append((float(t), np.asarray(xy, dtype=float)[:2].copy(), cov))

    def take(self) -> Track | None:
        """The frames since the last ``take`` (None if none), and start again."""
        if not self.rows:
            return None
        t, xy, cov = zip(*self.rows)
        self.rows = []
        return Track(np.array(t), np.array(xy), np.array(cov))


class RobotSightings:
    """track : our frames since the last round summary; waiting : our sightings (None when we do
    not fuse: a faulty robot, or one alone, still publishes its track)."""

    def __init__(self, params: SightingParams, fusing: bool) -> None:
        self.track = TrackLog()
        self.waiting = Sightings(params) if fusing else None

    @property
    def counts(self) -> dict[str, int]:
        """What became of our sightings (``swarm.core.sightings.OUTCOMES``; empty when we do not fuse)."""
        return {} if self.waiting is None else dict(self.waiting.counts)

    def on_frame(self, filt: FastSLAM2, frame: Frame, pose: np.ndarray) -> None:
        """After the filter's step: hold its particles' poses for the frame's sightings; log our pose (3,)."""
        if self.waiting is not None and frame.robots_seen:
            filt.state = self.waiting.hold(filt.state, frame)
        self.track.add(frame.t, pose, position_spread(filt.weights, filt.state.pose, pose[:2]))

    def on_peer_track(self, robot: str, track: Track | None) -> None:
        """A peer's round summary brought its track."""
        if self.waiting is not None and track is not None:
            self.waiting.take_track(robot, track)

    def weigh(self, filt: FastSLAM2, now: float, trust: Mapping[str, TrustState]) -> None:
        """At a round: weigh the filter by the sightings the peers' tracks now cover (``Sightings.apply``);
        a peer that ``trust`` excluded is left out, a suspect's track still meets the gate."""
        if self.waiting is None:
            return
        p = filt.params
        filt.replace_state(self.waiting.apply(
            filt.state, now, lambda r: trust.get(r) is not TrustState.EXCLUDED,
            lambda z: rb.observation_cov(z, p.sigma_r, p.sigma_b, p.range_ref)[0], p.neff_ratio, filt.rng))

    def state_dict(self) -> dict:
        """The track's frames and the waiting sightings (a checkpoint)."""
        return {"track": list(self.track.rows),
                "waiting": None if self.waiting is None else self.waiting.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        self.track.rows = list(d["track"])
        if self.waiting is not None and d.get("waiting") is not None:
            self.waiting.load_state_dict(d["waiting"])
