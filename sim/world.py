"""The simulated world: true vehicles on their routes, noisy controls and observations.

Each robot has its own random stream (``seed``, robot index), so frames do not depend
on which other robots exist or on what the filters do with them. At an observation step a
robot also measures the other robots in its sensor's view (range and bearing to their true
positions, the landmarks' sensor model: the frame's robot sightings), from a stream of its own
(``sighting_rng``), so its landmark observations are the same with or without other robots.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from swarm.core.frames import Frame
from sim.scenario import Scenario
from sim.sensor import observe
from sim.vehicle import Driver, drive_step


def world_rng(seed: int, index: int) -> np.random.Generator:
    """Random stream of robot ``index``'s true motion and sensor noise."""
    return np.random.default_rng([seed, 0, index])


def sighting_rng(seed: int, index: int) -> np.random.Generator:
    """Random stream of robot ``index``'s measurements of the other robots."""
    return np.random.default_rng([seed, 3, index])


class World:
    """Steps every robot of ``scenario`` together; ``step`` is the integer step counter."""

    def __init__(self, scenario: Scenario, seed: int):
        self.scenario = scenario
        self.params = scenario.params
        self.step = 0
        self.poses = {r.id: r.start.astype(float).copy() for r in scenario.robots}
        self._drivers = {r.id: Driver(r.waypoints, r.loops) for r in scenario.robots}
        self._rngs = {r.id: world_rng(seed, i) for i, r in enumerate(scenario.robots)}
        self._sight_rngs = {r.id: sighting_rng(seed, i) for i, r in enumerate(scenario.robots)}

    @property
    def landmarks(self) -> np.ndarray:
        """True landmark positions (M, 2) [m]; ids are row indices."""
        return self.scenario.landmarks

    def is_observation_step(self, step: int) -> bool:
        """True on every ``observe_every``-th step (integer arithmetic, never summed floats)."""
        return step % self.params.observe_every == 0

    def advance(self) -> dict[str, Frame]:
        """Advance one step; returns each robot's frame for the new step."""
        self.step += 1
        p, k = self.params, self.step
        frames = {}
        for rid, driver in self._drivers.items():
            rng = self._rngs[rid]
            self.poses[rid], u = drive_step(driver, self.poses[rid], p, rng)
            if self.is_observation_step(k):
                z, ids = observe(self.poses[rid], self.landmarks, p, rng)
                frames[rid] = Frame(rid, k, k * p.dt, p.dt, u, True, z, ids)
            else:
                frames[rid] = Frame(rid, k, k * p.dt, p.dt, u)
        if self.is_observation_step(k) and len(frames) > 1:
            frames = self._sightings(frames)
        return frames

    def _sightings(self, frames: dict[str, Frame]) -> dict[str, Frame]:
        """The frames with each robot's measurements of the others, once every robot has moved."""
        ids = list(self.poses)
        where = np.array([self.poses[r][:2] for r in ids])
        out = {}
        for i, rid in enumerate(ids):
            others = [j for j in range(len(ids)) if j != i]
            z, seen = observe(self.poses[rid], where[others], self.params, self._sight_rngs[rid])
            out[rid] = frames[rid] if not len(seen) else dataclasses.replace(
                frames[rid], robots_seen=tuple(ids[others[j]] for j in seen), z_robots=z)
        return out

    def done(self) -> bool:
        """True once the scenario's step count is reached."""
        return self.step >= self.scenario.steps


def in_range(poses: dict[str, np.ndarray], comm_range: float | None) -> list[tuple[str, str]]:
    """Ordered pairs (a, b), a != b, of robots that can talk: |p_a - p_b| <= comm_range [m]
    (everyone when comm_range is None); poses : robot -> (3,) true pose. Sorted."""
    ids = sorted(poses)
    return [(a, b) for a in ids for b in ids if a != b and
            (comm_range is None or np.hypot(*(poses[a][:2] - poses[b][:2])) <= comm_range)]
