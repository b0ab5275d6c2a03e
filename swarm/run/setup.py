"""The robot cores of a run, configured once for both ways of running them.

``scenario_core`` / ``dataset_core`` give the ``CoreConfig`` of robot ``index``: the
in-process run (``swarm.run.simulate``, ``swarm.run.dataset``) builds N of them, a robot
process (``swarm.node.robot``) one. Defaults are written once: the core's in ``CoreConfig``
and the constants it uses (``swarm.core.peers.PEER_TTL_S``), the nodes' in
``swarm.node.config``; the command line reads both (``swarm.cli.robot``, ``swarm.cli.world``).
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from sim.dataset_plan import DatasetPlan
from sim.scenario import Scenario, ScenarioError
from swarm.core.feedback import Feedback
from swarm.core.sightings import SightingParams
from swarm.core.fusion.fuse import Association
from swarm.core.fusion.trust import TrustParams
from swarm.core.fusion.rules import RULES, shared_frame_conflict
from swarm.core.fusion.types import FusionParams
from swarm.core.peers import PEER_TTL_S
from swarm.core.robot import CoreConfig, Motion, RobotCore
from swarm.core.schedule import RoundSchedule
from swarm.run.condense import SoloSmoother


def check_methods(methods: Sequence[str], known_starts: bool = True,
                  association: Association = Association.ID) -> tuple[str, ...]:
    """``methods`` as a tuple; ValueError naming an unknown one; ScenarioError (bad input) for ddf
    where it cannot run: its marginals are in the robots' shared start frame, on the true ids."""
    unknown = [m for m in methods if m not in RULES]
    if unknown:
        raise ValueError(f"unknown fusion method {unknown[0]!r} (known: {', '.join(RULES)})")
    why = shared_frame_conflict(methods, known_starts, Association(association) is Association.ID)
    if why is not None:
        raise ScenarioError(why)
    return tuple(methods)


def make_core(cfg: CoreConfig, truth: Callable[[], np.ndarray], clock: Callable[[], float]) -> RobotCore:
    """``RobotCore(cfg, truth, clock)`` with its condenser when it fuses with ddf."""
    return RobotCore(cfg, truth, clock, condenser_for(cfg))


def condenser_for(cfg: CoreConfig) -> SoloSmoother | None:
    """The robot's own-data smoother when it fuses with ddf (``swarm.run.condense``), else None."""
    if "ddf" not in cfg.methods:
        return None
    return SoloSmoother(cfg.start, cfg.params, cfg.motion_model())


def scenario_core(sc: Scenario, index: int, seed: int, methods: Sequence[str] = (),
                  fusion: FusionParams = FusionParams(), association: Association = Association.ID,
                  publish_every: int = 0, peer_ttl_s: float = PEER_TTL_S, feedback: Feedback = Feedback.OFF,
                  trust: bool = True, sightings: bool = False) -> CoreConfig:
    """Robot ``index`` of scenario ``sc``: rounds every ``sc.params.fuse_every`` steps and at the last;
    trust : ``robust`` judges the peers (``swarm.core.fusion.trust``, default parameters); with
    ``sc.known_starts`` False the filter starts at (0, 0, 0), the origin of the robot's own frame;
    sightings : as ``dataset_core``."""
    spec = sc.robots[index]
    schedule = RoundSchedule.periodic(sc.steps, sc.params.fuse_every, publish_every)
    start = spec.start if sc.known_starts else np.zeros(3)
    return CoreConfig(spec.id, index, start, sc.params, seed, schedule,
                      check_methods(methods, sc.known_starts, association), fusion, Association(association),
                      sc.faults, Motion.BICYCLE, len(sc.landmarks), len(sc.robots),
                      peer_ttl_s, Feedback(feedback), TrustParams() if trust else None, sc.known_starts,
                      sightings=SightingParams() if sightings else None)


def dataset_core(p: DatasetPlan, index: int, seed: int, methods: Sequence[str] = (),
                 fusion: FusionParams = FusionParams(), peer_ttl_s: float = PEER_TTL_S,
                 feedback: Feedback = Feedback.OFF, trust: bool = True, sightings: bool = False) -> CoreConfig:
    """Robot ``index`` of a dataset plan: its planned rounds, the unicycle model, the dataset's noise
    (``trust`` as ``scenario_core``); with ``p.scenario.known_starts`` False the filter starts at
    (0, 0, 0) instead of the ground-truth start and peers are aligned by the barcodes' ids;
    sightings : its measurements of the other robots weigh its particles (``swarm.core.sightings``)."""
    sc = p.scenario
    spec = sc.robots[index]
    rp = p.robot[spec.id]
    schedule = RoundSchedule.planned(rp.frames, rp.rounds_after, rp.last_round)
    start = spec.start if sc.known_starts else np.zeros(3)
    return CoreConfig(spec.id, index, start, sc.params, seed, schedule, check_methods(methods, sc.known_starts),
                      fusion, Association.ID, sc.faults, Motion.UNICYCLE, len(sc.landmarks), len(sc.robots), peer_ttl_s,
                      Feedback(feedback), TrustParams() if trust else None, sc.known_starts,
                      sightings=SightingParams() if sightings else None)
