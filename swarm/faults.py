"""Corrupt a robot's *published* map (scenario ``faults``); its own filter is untouched."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim.scenario import Fault
from swarm.fusion.types import RobotMap, local_estimates


def corrupt(m: RobotMap, fault: Fault, truth: np.ndarray, rng: np.random.Generator) -> RobotMap:
    """The map robot ``m.robot`` publishes under ``fault``.

    offset: every particle's landmark positions shifted by (dx, dy) [m].
    noise: each landmark's particle cloud moved so its mean is truth + N(0, sigma^2 I) [m].
    truth : (M, 2) true landmarks.
    """
    if fault.kind == "offset":
        shift = np.array([fault.dx, fault.dy], dtype=m.positions.dtype)
        return replace(m, positions=m.positions + shift)
    centre = truth[m.ids] + rng.normal(0.0, fault.sigma, size=(len(m.ids), 2))
    delta = (centre - local_estimates(m)).astype(m.positions.dtype)
    return replace(m, positions=m.positions + delta[:, None, :])


def active_fault(faults: tuple[Fault, ...], robot: str, step: int) -> Fault | None:
    """The fault of ``robot`` in force at ``step`` (None if honest)."""
    for f in faults:
        if f.robot == robot and step >= f.from_step:
            return f
    return None
