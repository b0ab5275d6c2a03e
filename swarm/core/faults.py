"""Corrupt a robot's *published* map and track (scenario ``faults``); its own filter is untouched."""
from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from swarm.core.fusion.types import RobotMap, Track, local_estimates


class FaultKind(str, Enum):
    """What a faulty robot does to the map it publishes."""

    OFFSET = "offset"  # every landmark shifted by (dx, dy) [m]
    NOISE = "noise"  # every landmark replaced by truth + N(0, sigma^2 I) [m]
    DRIFT = "drift"  # every landmark shifted by (vx, vy) [m/step] x (steps since from_step)
    ROTATE = "rotate"  # every landmark rotated by angle [rad] about (cx, cy) [m]


@dataclass(frozen=True)
class Fault:
    """A robot whose *published* map is corrupted from ``from_step`` on (its filter is not).

    offset: positions shifted by (dx, dy) [m]. noise: positions replaced by truth +
    N(0, sigma^2) [m]. drift: shifted by (vx, vy) * (k - from_step) at step k, vx/vy in
    [m/step] (a slow drift that starts at from_step). rotate: rotated by ``angle`` [rad,
    counter-clockwise] about the point (cx, cy) [m]. Fields of the other kinds are unused.
    """

    robot: str
    kind: FaultKind
    dx: float = 0.0
    dy: float = 0.0
    sigma: float = 0.0
    from_step: int = 0
    vx: float = 0.0
    vy: float = 0.0
    angle: float = 0.0
    cx: float = 0.0
    cy: float = 0.0

    def __post_init__(self) -> None:
        """Accept the kind's string value too ("offset"), stored as the FaultKind."""
        object.__setattr__(self, "kind", FaultKind(self.kind))


def _shifted(m: RobotMap, shift: np.ndarray) -> RobotMap:
    """``m`` with every particle's landmark positions moved by shift (2,) [m]."""
    return replace(m, positions=m.positions + shift.astype(m.positions.dtype))


def _rotated(m: RobotMap, angle: float, centre: np.ndarray) -> RobotMap:
    """``m`` rotated by ``angle`` [rad] about centre (2,) [m]; covariances rotated too."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    pos = (m.positions.astype(float) - centre) @ rot.T + centre  # z' = R (z - p) + p
    cov = rot @ m.covariances.astype(float) @ rot.T  # P' = R P R^T
    return replace(m, positions=pos.astype(m.positions.dtype),
                   covariances=cov.astype(m.covariances.dtype))


def corrupt(m: RobotMap, fault: Fault, truth: np.ndarray, rng: np.random.Generator,
            step: int | None = None) -> RobotMap:
    """The map robot ``m.robot`` publishes under ``fault`` at step ``step``.

    offset: every particle's landmark positions shifted by (dx, dy) [m].
    noise: each landmark's particle cloud moved so its mean is truth + N(0, sigma^2 I) [m].
    drift: shifted by (vx, vy) * max(0, step - from_step) [m]; needs ``step``.
    rotate: rotated by angle [rad] about (cx, cy) [m].
    truth : (M, 2) true landmarks (noise only); rng : noise only.
    A ``condensed`` marginal (the ddf rule's input) has its mean corrupted the same way (after the
    particles, so they draw the same noise as without it); its information is sent unchanged.
    A ``track`` (robot sightings) is moved as well, last (``_corrupted_track``): a faulty robot lies
    about where it was as about where the landmarks are.
    """
    out = _corrupted(m, fault, truth, rng, step)
    if m.condensed is not None:
        c = m.condensed
        moved = _corrupted(_points(c.ids, c.mean, np.zeros((len(c.ids), 2, 2))), fault, truth, rng, step)
        out = replace(out, condensed=replace(c, mean=moved.positions[:, 0, :].astype(float)))
    if m.track is not None and len(m.track.t):
        out = replace(out, track=_corrupted_track(m.track, fault, rng, step))
    return out


def _corrupted_track(tr: Track, fault: Fault, rng: np.random.Generator, step: int | None) -> Track:
    """The track (T positions) a faulty robot publishes: moved as its landmarks are (offset, drift,
    rotate, covariances rotated too); noise: each position + N(0, sigma^2 I) [m] (its true poses are
    not the core's to know)."""
    if fault.kind is FaultKind.NOISE:
        return replace(tr, xy=tr.xy + rng.normal(0.0, fault.sigma, size=tr.xy.shape))
    moved = _corrupted(_points(np.arange(len(tr.t)), tr.xy, tr.cov), fault, np.zeros((0, 2)), rng, step)
    return replace(tr, xy=moved.positions[:, 0, :].astype(float), cov=moved.covariances.astype(float))


def _points(ids: np.ndarray, xy: np.ndarray, cov: np.ndarray) -> RobotMap:
    """Points xy (P, 2) [m] with covariances cov (P, 2, 2) as a one-particle map (ids (P,), sorted), so
    a marginal's mean or a track is corrupted by the map's own code."""
    return RobotMap("points", np.ones(1), ids, xy[:, None, :], cov, np.zeros(len(ids), np.int64))


def _corrupted(m: RobotMap, fault: Fault, truth: np.ndarray, rng: np.random.Generator,
               step: int | None) -> RobotMap:
    if fault.kind is FaultKind.OFFSET:
        return _shifted(m, np.array([fault.dx, fault.dy]))
    if fault.kind is FaultKind.DRIFT:
        if step is None:
            raise ValueError(f"{m.robot}: a drift fault needs the step")
        elapsed = max(0, step - fault.from_step)
        return _shifted(m, np.array([fault.vx, fault.vy]) * elapsed)  # v * (k - k0)
    if fault.kind is FaultKind.ROTATE:
        return _rotated(m, fault.angle, np.array([fault.cx, fault.cy]))
    centre = truth[m.ids] + rng.normal(0.0, fault.sigma, size=(len(m.ids), 2))
    delta = (centre - local_estimates(m)).astype(m.positions.dtype)
    return replace(m, positions=m.positions + delta[:, None, :])


def active_fault(faults: tuple[Fault, ...], robot: str, step: int) -> Fault | None:
    """The fault of ``robot`` in force at ``step`` (None if honest)."""
    for f in faults:
        if f.robot == robot and step >= f.from_step:
            return f
    return None
