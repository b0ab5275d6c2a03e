"""What a robot's core is configured with and what it returns (``swarm.core.robot.RobotCore``):
``CoreConfig``, the vehicle ``Motion``, the random streams of its filter and its faults, and its
outputs ``MapOut`` (a summary to publish), ``FuseDue`` (a round to fuse) and ``Fused`` (a round's
fused maps)."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from swarm.core.faults import Fault
from swarm.core.feedback import Feedback
from swarm.core.fusion.fuse import TRUST_RULES, Association
from swarm.core.fusion.trust import TrustParams
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap
from swarm.core.motion import BicycleModel, MotionModel, UnicycleModel
from swarm.core.params import Params
from swarm.core.peers import PEER_TTL_S
from swarm.core.schedule import RoundSchedule
from swarm.core.sightings import SightingParams


class Motion(str, Enum):
    """The vehicle model of a robot's filter."""

    BICYCLE = "bicycle"  # simulated vehicles (Bailey's model, paper eq. 1)
    UNICYCLE = "unicycle"  # MRCLAM odometry (v, omega)


def filter_rng(seed: int, index: int) -> np.random.Generator:
    """Random stream of robot ``index``'s filter (proposal samples, resampling)."""
    return np.random.default_rng([seed, 1, index])


def fault_rng(seed: int, index: int, step: int) -> np.random.Generator:
    """Random stream of robot ``index``'s faulted summary of ``step`` (noise faults)."""
    return np.random.default_rng([seed, 2, index, step])


@dataclass(frozen=True)
class CoreConfig:
    """Who a robot is and what it runs. index : its place in the run (random streams);
    start : (3,) start pose [m, m, rad]; capacity : landmarks to allocate; n_robots : robots
    in the run (one robot alone does not fuse); peer_ttl_s : how long a lost peer's map is fused [s];
    trust : how ``robust`` judges peers (``swarm.core.fusion.evidence.TrustParams``), None = not at all;
    known_starts : False: ``start`` is the origin of the robot's own frame and peers' maps are fused
    only through the transforms the robot finds (``swarm.core.align_swarm``; docs/alignment.md);
    sightings : how its measurements of peers weigh its particles, None = they are not used."""

    robot: str
    index: int
    start: np.ndarray
    params: Params
    seed: int
    schedule: RoundSchedule
    methods: tuple[str, ...] = ()
    fusion: FusionParams = field(default_factory=FusionParams)
    association: Association = Association.ID
    faults: tuple[Fault, ...] = ()
    motion: Motion = Motion.BICYCLE
    capacity: int = 0
    n_robots: int = 1
    peer_ttl_s: float = PEER_TTL_S
    feedback: Feedback = Feedback.OFF
    trust: TrustParams | None = field(default_factory=TrustParams)  # None: robust without peer trust
    known_starts: bool = True
    align_recheck_every: int = 5  # unknown starts: rounds between searches of an accepted transform
    sightings: SightingParams | None = None  # robot sightings (swarm.core.sightings); None: not used

    @property
    def uses_trust(self) -> bool:
        """The robot judges its peers (``swarm.core.fusion.trust``): it fuses with a rule that takes trust."""
        return self.trust is not None and self.fusing and any(m in TRUST_RULES for m in self.methods)

    def motion_model(self) -> MotionModel:
        """The filter's vehicle model: the unicycle, or the bicycle with the params' wheelbase."""
        return UnicycleModel() if self.motion is Motion.UNICYCLE else BicycleModel(self.params.wheelbase)

    @property
    def feedback_method(self) -> str | None:
        """The rule whose fused map is folded back: ``robust`` if it runs, else the first method
        (``--fusion ddf`` feeds ddf back; with robust beside it, robust, which MRCLAM needs: ddf's
        map there is 2.2x the optimum and folding it back made the local maps 0.85 m, not 0.23)."""
        if self.feedback is Feedback.OFF or not self.methods:
            return None
        return "robust" if "robust" in self.methods else self.methods[0]

    @property
    def honest(self) -> bool:
        return not any(f.robot == self.robot for f in self.faults)

    @property
    def fusing(self) -> bool:
        """Only honest robots with peers fuse (a faulty robot's own fused map is not evaluated)."""
        return bool(self.methods) and self.honest and self.n_robots > 1


@dataclass(frozen=True)
class MapOut:
    """A summary to publish. step : its step; t : time [s]; pose : (3,) estimate; at_round : a round's."""

    step: int
    t: float
    pose: np.ndarray
    summary: RobotMap
    at_round: bool


@dataclass(frozen=True)
class FuseDue:
    """A fusion round of ``step`` to run on the robot's own (honest) summary ``own``."""

    step: int
    own: RobotMap


@dataclass(frozen=True)
class Fused:
    """A round's outcome: per method the fused map; peers : the peers whose maps took part."""

    step: int
    maps: dict[str, FusedMap]
    peers: tuple[str, ...]
