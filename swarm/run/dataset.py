"""Replay a real multi-robot dataset (UTIAS MRCLAM) through the robot cores, in one process.

The plan (``sim.dataset_plan``) gives every robot's frames on the common tick clock and
the fusion rounds; the frames are fed in time order to the same ``RobotCore`` a robot
process runs, and ``swarm.run.delivery`` runs each round once every robot has
published it (before any frame after the round's time).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

from sim.dataset_plan import FUSE_EVERY_S, MRCLAM_PARAMS, DatasetPlan, plan
from swarm.core.feedback import Feedback
from swarm.core.fusion.types import FusionParams
from swarm.core.params import Params
from swarm.run.delivery import Delivery
from swarm.run.result import RunResult, build_run_result, dataset_result, sighting_extra
from swarm.run.setup import dataset_core, make_core


def replay_plan(p: DatasetPlan, methods: Sequence[str] = (), fusion: FusionParams = FusionParams(), seed: int = 1,
                progress: Callable[[int], None] | None = None, feedback: Feedback = Feedback.OFF,
                trust: bool = True, sightings: bool = False) -> RunResult:
    """Run the cores over plan ``p``; progress gets the percentage of frames done; trust : as
    ``swarm.run.simulate.simulate``; sightings : the robots weigh their particles by their
    measurements of each other (``swarm.core.sightings``)."""
    sc = p.scenario
    cores = {r.id: make_core(dataset_core(p, i, seed, methods, fusion, feedback=feedback, trust=trust,
                                          sightings=sightings),
                             lambda: sc.landmarks,
                             lambda: 0.0)
             for i, r in enumerate(sc.robots)}
    delivery = Delivery(cores, None)
    for rid, core in cores.items():
        delivery.take(rid, core.begin())
    delivery.deliver()
    cursor = {rid: iter(fs) for rid, fs in p.frames.items()}
    for n, rid in enumerate(p.order):
        delivery.take(rid, cores[rid].on_frame(next(cursor[rid])))
        delivery.deliver()
        if progress is not None and n % 1000 == 0:
            progress(100 * n // len(p.order))
    records = {rid: c.recorder.record() for rid, c in cores.items()}
    truth = {rid: records[rid].traj_est for rid in cores}  # replaced by the ground truth below
    res = dataset_result(p, build_run_result(sc, seed, records, truth, sc.landmarks, list(methods)))
    res.extra["feedback"] = Feedback(feedback).value
    res.extra["peer_trust"] = "on" if trust else "off"
    res.extra.update(sighting_extra(cores, sightings))
    if not sc.known_starts:
        res.alignment = {rid: c.alignment.report() for rid, c in cores.items() if c.alignment is not None}
    return res


def simulate_dataset(folder: str | Path, methods: Sequence[str] = (), fusion: FusionParams = FusionParams(),
                     robots: Sequence[str] | None = None, t_end: float | None = None,
                     params: Params = MRCLAM_PARAMS, fuse_every_s: float = FUSE_EVERY_S, seed: int = 1,
                     progress: Callable[[int], None] | None = None,
                     feedback: Feedback = Feedback.OFF) -> RunResult:
    """Replay an MRCLAM run folder; dataset counts go to ``RunResult.extra["dataset"]``.

    robots : subset of "r1".."r5" (default all); t_end : stop after this many seconds;
    feedback : as ``replay_plan``.
    """
    p = plan(folder, t_end=t_end, fuse_every_s=fuse_every_s, robots=robots, params=params)
    return replay_plan(p, methods, fusion, seed, progress, feedback)
