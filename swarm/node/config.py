"""What the node processes run: a robot's core configuration plus the node's own policies, and the world's.

Light on purpose (dataclasses and enums; the core's and the world's types only as annotations):
every ``cslam`` start-up builds the command line, which takes its flags' defaults and choices
from here (``RobotConfig.wait_peers_s``, ``[w.value for w in MapWire]``, ...), so each default
is written once. ``swarm.node.robot.scenario_robot`` builds a RobotConfig from a scenario.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim.scenario import Scenario
    from swarm.core.robot import CoreConfig


@dataclass(frozen=True)
class Pace:
    """How fast the world steps: ``factor`` times real time, or lockstep (``factor`` None: step
    k + 1 only after every live robot acknowledged step k)."""

    factor: float | None = None

    @property
    def lockstep(self) -> bool:
        return self.factor is None

    def __str__(self) -> str:
        return "lockstep" if self.factor is None else ("realtime" if self.factor == 1.0 else f"{self.factor:g}")


LOCKSTEP = Pace(None)
REALTIME = Pace(1.0)


class MapWire(str, Enum):
    """How a robot puts its map on the wire."""

    SUMMARY = "summary"  # a full MapSummary every time (every particle, float32)
    COMPACT = "compact"  # MapUpdate: distinct positions once, deltas on the last full one (protocol/delta.py)


@dataclass(frozen=True)
class RobotConfig:
    """One robot node: its core (``swarm.run.setup``) and how the node runs it.

    scenario : the run's scenario (dataset robots: steps = their frame count). pace : in
    lockstep the world waits for StepDone and fusion waits (at most wait_peers_s [s]) for
    peers' maps. checkpoint_every [steps, 0: only on SIGTERM]; world_timeout_s, stall_s [s].
    """

    core: CoreConfig
    scenario: Scenario
    swarm: str
    pace: Pace
    wait_peers_s: float = 10.0
    state_dir: str | None = None
    checkpoint_every: int = 100
    resume: bool = False
    world_timeout_s: float = 600.0
    stall_s: float = 15.0  # stuck this long behind a gap the archive does not fill: rejoin (0: never)
    map_wire: MapWire = MapWire.SUMMARY

    @property
    def lockstep(self) -> bool:
        return self.pace.lockstep

    @property
    def robot(self) -> str:
        return self.core.robot

    @property
    def index(self) -> int:
        return self.core.index

    @property
    def seed(self) -> int:
        return self.core.seed

    @property
    def methods(self) -> tuple[str, ...]:
        return self.core.methods if self.core.fusing else ()

    @property
    def steps(self) -> int:
        """The robot's frame count (the last wire step)."""
        return self.core.schedule.frames


@dataclass(frozen=True)
class WorldConfig:
    """The world node (``swarm.node.world``): its run, its pace, and how long it waits [s].

    wait_robots_s : for every robot at the start; step_timeout_s : lockstep, for a step's
    StepDones; linger_s : serving truth and archive after the last step; resume_wait_s :
    ``resume``, for the live robots' statuses. source : a stepping source instead of
    ``sim.world.World`` (``sim.dataset_world.DatasetWorld``), or None. burst_s : paced runs
    publish the frames of burst_s [s] of world time together, each burst when its last step is
    due (a frame at most burst_s late), each robot's as one ``SensorFrames`` message (0: every
    step on its own, one ``SensorFrame`` each; ``swarm.node.burst``): a robot then wakes ~10 times a
    second instead of 40, and a frame costs it less (bench/scale.py: swarm-8 at realtime 0.55 ->
    0.44 cores, the world 0.12 -> 0.08). lockstep_batch : lockstep runs send this many steps at once
    (one ``SensorFrames`` per robot) and make the next batch while the robots filter this one: the
    world waits for the StepDones of the batch before, not of every step (a robot acks once per
    message, and before a round its filter waits for). The robots' fusion rounds take their peers'
    summaries by step, so the outputs are those of one step at a time (``cslam up``, paper-square:
    9.5 -> 4.4 s, the same maps bit for bit).
    """

    scenario: Scenario
    seed: int
    swarm: str
    pace: Pace = LOCKSTEP
    wait_robots_s: float = 30.0
    step_timeout_s: float = 60.0
    linger_s: float = 10.0
    resume: bool = False
    resume_wait_s: float = 10.0
    source: object | None = None
    burst_s: float = 0.1
    lockstep_batch: int = 20
