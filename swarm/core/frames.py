"""The unit of sensor data a robot's filter consumes: one control step, maybe an observation epoch."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _empty_z() -> np.ndarray:
    return np.zeros((0, 2))


def _empty_ids() -> np.ndarray:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class Frame:
    """One robot's data for one step.

    robot : robot id.
    step : integer step counter (1-based; the state after ``step`` controls).
    t : time of the step [s] (sim: step * dt; datasets: the odometry timestamp).
    dt : duration of the control [s].
    control : (2,) noisy control as the robot measured it (Bicycle: V [m/s], G [rad];
        unicycle: v [m/s], omega [rad/s]).
    observed : True on an observation epoch (even with no landmark in view).
    z : (K, 2) range [m], bearing [rad] of the observed landmarks.
    ids : (K,) landmark ids (known data association).
    robots_seen : (J,) the other robots measured at this step (datasets: MRCLAM's robot barcodes).
    z_robots : (J, 2) range [m], bearing [rad] of each of them.
    """

    robot: str
    step: int
    t: float
    dt: float
    control: np.ndarray
    observed: bool = False
    z: np.ndarray = field(default_factory=_empty_z)
    ids: np.ndarray = field(default_factory=_empty_ids)
    robots_seen: tuple[str, ...] = ()
    z_robots: np.ndarray = field(default_factory=_empty_z)
