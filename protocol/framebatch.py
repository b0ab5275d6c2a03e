"""``SensorFrames``: a burst of one robot's consecutive sensor frames in one message.

A paced world (``cslam world --pace realtime|FACTOR``) sends the frames of a burst
(``--burst`` seconds of world time) together: one Zenoh put and one decode per robot and
burst instead of one per step. The frames are stored by column (a struct of arrays, with
per-frame row counts for the observations and the robot sightings), so a burst is checked
once. ``frames()`` gives back the ``swarm.core.frames.Frame`` of every step, bit for bit
what ``SensorFrame.to_frame`` gives for the same frame sent alone. A lockstep world sends its
batches of steps (``cslam world --lockstep-batch``) the same way; the frame archive still answers
one ``SensorFrame`` per step.
"""
from __future__ import annotations

from typing import Literal, Sequence

import numpy as np
from pydantic import Field

from protocol.base import Message, fail
from protocol.errors import SCHEMA
from protocol.fields import Name, array_field, as_rows, no_rows, require_unique
from swarm.core.frames import Frame


def _no_counts() -> np.ndarray:
    """Default of ``robot_counts``: empty, no robot seen in any frame of the batch."""
    return np.zeros(0, dtype=np.int64)


class SensorFrames(Message):
    """B >= 1 consecutive frames of one robot (wire twin of a list of ``Frame``).

    steps (B,) int64 strictly increasing >= 0; t (B,) float64 [s]; dt (B,) float64 [s] >= 0;
    control (B, 2) float64 [m/s, rad]; observed (B,) bool;
    counts (B,) int64 >= 0 landmark observations of each frame, summing to Z;
    z (Z, 2) float64 range [m] and bearing [rad], frame by frame; ids (Z,) int64 >= 0;
    robot_counts (B,) int64 >= 0 robots each frame measured (empty: none at all), summing to JB;
    robots_seen (JB,) names, unique within a frame and never ``robot``; z_robots (JB, 2) float64
    range [m] >= 0 and bearing [rad].
    """

    kind: Literal["sensor_frames"] = "sensor_frames"
    robot: Name
    steps: array_field("int64", "B")
    t: array_field("float64", "B")
    dt: array_field("float64", "B")
    control: array_field("float64", "B", 2)
    observed: array_field("bool", "B")
    counts: array_field("int64", "B")
    z: array_field("float64", "Z", 2)
    ids: array_field("int64", "Z")
    robot_counts: array_field("int64", "BR") = Field(default_factory=_no_counts)
    robots_seen: list[Name] = Field(default_factory=list)
    z_robots: array_field("float64", "JB", 2) = Field(default_factory=no_rows)

    def _bound(self) -> dict[str, int]:
        return {"JB": len(self.robots_seen)}

    def _check(self) -> None:
        b = len(self.steps)
        if b == 0:
            fail(SCHEMA, "a frame batch holds at least one frame")
        if (self.steps < 0).any() or (b > 1 and (np.diff(self.steps) <= 0).any()):
            fail(SCHEMA, "steps must be >= 0 and strictly increasing")
        if (self.dt < 0).any():
            fail(SCHEMA, "dt must be >= 0")
        if (self.counts < 0).any() or int(self.counts.sum()) != len(self.ids):
            fail(SCHEMA, "counts must be >= 0 and sum to the observation rows")
        if (self.ids < 0).any():
            fail(SCHEMA, "landmark ids must be >= 0")
        self._check_sightings(b)

    def _check_sightings(self, b: int) -> None:
        rc = self.robot_counts
        if len(rc) == 0:
            if self.robots_seen:
                fail(SCHEMA, "robots_seen needs robot_counts")
            return
        if len(rc) != b or (rc < 0).any() or int(rc.sum()) != len(self.robots_seen):
            fail(SCHEMA, "robot_counts must be B counts >= 0 summing to the robots seen")
        if (self.z_robots[:, 0] < 0).any():
            fail(SCHEMA, "robot ranges must be >= 0")
        at = 0
        for n in rc.tolist():
            require_unique(self.robots_seen[at:at + n], "robots_seen within a frame")
            at += n
        if self.robot in self.robots_seen:
            fail(SCHEMA, "a robot does not see itself")

    def frames(self) -> list[Frame]:
        """The B frames, in step order (writable float64/int64 copies, bit-exact)."""
        cuts = np.cumsum(self.counts)[:-1]
        zs, idss = np.split(self.z, cuts), np.split(self.ids, cuts)
        rc = self.robot_counts if len(self.robot_counts) else np.zeros(len(self.steps), dtype=np.int64)
        rcuts = np.cumsum(rc)
        starts = rcuts - rc
        return [Frame(robot=self.robot, step=int(self.steps[i]), t=float(self.t[i]), dt=float(self.dt[i]),
                      control=self.control[i].copy(), observed=bool(self.observed[i]),
                      z=zs[i].copy(), ids=idss[i].copy(),
                      robots_seen=tuple(self.robots_seen[starts[i]:rcuts[i]]),
                      z_robots=as_rows(self.z_robots[starts[i]:rcuts[i]]).copy())
                for i in range(len(self.steps))]

    @classmethod
    def from_frames(cls, frames: Sequence[Frame]) -> SensorFrames:
        """Build from B >= 1 frames of one robot in step order (arrays cast to float64/int64)."""
        if not frames:
            raise ValueError("a frame batch needs at least one frame")
        robot = frames[0].robot
        if any(f.robot != robot for f in frames):
            raise ValueError("a frame batch holds one robot's frames")
        zs = [as_rows(f.z) for f in frames]
        zr = [as_rows(f.z_robots) for f in frames]
        seen = [str(r) for f in frames for r in f.robots_seen]
        return cls(robot=robot, steps=np.array([f.step for f in frames], dtype=np.int64),
                   t=np.array([f.t for f in frames], dtype=np.float64),
                   dt=np.array([f.dt for f in frames], dtype=np.float64),
                   control=np.array([np.asarray(f.control, dtype=np.float64) for f in frames]).reshape(-1, 2),
                   observed=np.array([bool(f.observed) for f in frames]),
                   counts=np.array([len(z) for z in zs], dtype=np.int64),
                   z=np.concatenate(zs).reshape(-1, 2),
                   ids=np.concatenate([np.asarray(f.ids, dtype=np.int64).reshape(-1) for f in frames]),
                   robot_counts=(np.array([len(f.robots_seen) for f in frames], dtype=np.int64) if seen
                                 else _no_counts()),
                   robots_seen=seen, z_robots=np.concatenate(zr).reshape(-1, 2))
