"""``SensorFrame``: one robot's sensor data for one step, the world's message to a robot."""
from __future__ import annotations

import operator
from typing import Literal

import numpy as np
from pydantic import Field

from protocol.base import Message, fail
from protocol.errors import SCHEMA
from protocol.fields import Name, NonNeg, Uint, array_field, as_rows, no_rows, require_unique
from swarm.core.frames import Frame


class SensorFrame(Message):
    """One robot's sensor data for one step (wire twin of ``swarm.core.frames.Frame``).

    control (2,) float64; z (K, 2) float64 range [m], bearing [rad]; ids (K,) int64 >= 0.
    t, dt in [s]; step >= 0. Robot sightings: robots_seen the J other robots measured at this
    step (unique, not ``robot``), z_robots (J, 2) float64 range [m] >= 0, bearing [rad] of each;
    both empty by default (and when an older sender leaves them out).
    """

    kind: Literal["sensor_frame"] = "sensor_frame"
    robot: Name
    step: Uint
    t: float
    dt: NonNeg
    control: array_field("float64", 2)
    observed: bool
    z: array_field("float64", "K", 2)
    ids: array_field("int64", "K")
    robots_seen: list[Name] = Field(default_factory=list)
    z_robots: array_field("float64", "J", 2) = Field(default_factory=no_rows)

    def _bound(self) -> dict[str, int]:
        return {"J": len(self.robots_seen)}

    def _check(self) -> None:
        if (self.ids < 0).any():
            fail(SCHEMA, "landmark ids must be >= 0")
        require_unique(self.robots_seen, "robots_seen")
        if self.robot in self.robots_seen:
            fail(SCHEMA, "a robot does not see itself")
        if (self.z_robots[:, 0] < 0).any():
            fail(SCHEMA, "robot ranges must be >= 0")

    def to_frame(self) -> Frame:
        """Return the equivalent ``swarm.core.frames.Frame`` (writable float64/int64 copies, bit-exact)."""
        return Frame(robot=self.robot, step=self.step, t=self.t, dt=self.dt,
                     control=self.control.copy(), observed=self.observed,
                     z=self.z.copy(), ids=self.ids.copy(),
                     robots_seen=tuple(self.robots_seen), z_robots=self.z_robots.copy())

    @classmethod
    def from_frame(cls, frame: Frame) -> SensorFrame:
        """Build from a ``swarm.core.frames.Frame``; arrays cast to float64/int64 (exact if already)."""
        return cls(robot=frame.robot, step=operator.index(frame.step), t=float(frame.t),
                   dt=float(frame.dt), control=np.asarray(frame.control, dtype=np.float64),
                   observed=bool(frame.observed), z=as_rows(frame.z),
                   ids=np.asarray(frame.ids, dtype=np.int64).reshape(-1),
                   robots_seen=[str(r) for r in frame.robots_seen], z_robots=as_rows(frame.z_robots))
