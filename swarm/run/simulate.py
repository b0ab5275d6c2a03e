"""``cslam simulate`` in one process: the world, one ``RobotCore`` per robot, in-memory delivery.

Deterministic for a seed: the world and every filter draw from their own streams
(``sim.world.world_rng`` / ``swarm.core.robot.filter_rng``). The cores are the ones the
robot processes run (``swarm.run.setup``); ``swarm.run.delivery`` hands them each
other's summaries as the swarm does in lockstep, so ``cslam up --pace lockstep`` equals
this run bit for bit.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from sim.scenario import Scenario
from sim.world import World
from swarm.core.feedback import Feedback
from swarm.core.fusion.fuse import Association
from swarm.core.fusion.types import FusionParams
from swarm.core.robot import RobotCore
from swarm.run.delivery import Delivery
from swarm.run.result import RunResult, build_run_result, sighting_extra
from swarm.run.setup import make_core, scenario_core


def association_report(cores: dict[str, RobotCore], mode: Association) -> dict | None:
    """Association precision/recall summed over the run's distinct fusions (nn mode only)."""
    scores = [s for c in cores.values() for s in c.association_scores]
    if mode is Association.ID or not scores:
        return None
    tp = sum(s["true_positive"] for s in scores)
    pred = sum(s["pairs_predicted"] for s in scores)
    true = sum(s["pairs_true"] for s in scores)
    last = scores[-1]
    return {"mode": mode.value, "precision": tp / pred if pred else float("nan"),
            "recall": tp / true if true else float("nan"), "final_precision": last["precision"],
            "final_recall": last["recall"], "rounds": len(scores)}


def simulate(scenario: Scenario, seed: int, methods: Sequence[str] = (),
             fusion: FusionParams = FusionParams(), association: Association = Association.ID,
             progress: Callable[[int], None] | None = None, feedback: Feedback = Feedback.OFF,
             trust: bool = True, sightings: bool = False) -> RunResult:
    """Run ``scenario`` for its steps with seed ``seed``; fuse with ``methods`` every fuse_every steps.

    feedback : fold the fused map back into the filters (``swarm.core.feedback``).
    trust : ``robust`` judges the peers (``swarm.core.fusion.trust``); False: robust without trust.
    sightings : the robots weigh their particles by their measurements of each other (``swarm.core.sightings``).
    progress : called with the number of steps done (for a progress bar).
    """
    association = Association(association)
    world = World(scenario, seed)
    cores = {r.id: make_core(scenario_core(scenario, i, seed, methods, fusion, association, feedback=feedback,
                                           trust=trust, sightings=sightings),
                             lambda: scenario.landmarks, lambda: 0.0) for i, r in enumerate(scenario.robots)}
    delivery = Delivery(cores, scenario.comm_range)
    true = {rid: np.empty((scenario.steps + 1, 3)) for rid in cores}
    for rid in cores:
        true[rid][0] = world.poses[rid]
    while not world.done():
        frames = world.advance()
        for rid, frame in frames.items():
            delivery.take(rid, cores[rid].on_frame(frame))
            true[rid][world.step] = world.poses[rid]
        delivery.deliver(world.poses)
        if progress is not None:
            progress(world.step)
    records = {rid: c.recorder.record() for rid, c in cores.items()}
    res = build_run_result(scenario, seed, records, true, scenario.landmarks, list(methods))
    res.association = association_report(cores, association)
    if not scenario.known_starts:
        res.alignment = {rid: c.alignment.report() for rid, c in cores.items() if c.alignment is not None}
    res.extra["feedback"] = Feedback(feedback).value
    res.extra["peer_trust"] = "on" if trust else "off"
    res.extra.update(sighting_extra(cores, sightings))
    return res

