"""The batch optimum (``swarm.run.optimum_solve``) of a run: "optimum" over all honest robots, "optimum_solo" per robot.

A simulated run is regenerated from its scenario and seed (the world is deterministic and
draws from its own streams, so the frames are exactly those the filters consumed); an
MRCLAM run takes the frames its replay feeds the filters (``mrclam_frames`` then ``coalesce``,
as ``sim.dataset_plan.plan`` does, without the plan's merge and re-stepping, which the
optimum does not need), the unicycle model and the dataset filter noise ``MRCLAM_PARAMS``.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sim.dataset_plan import MRCLAM_PARAMS, coalesce, select_robots
from sim.mrclam import load_run
from sim.replay import initial_pose, landmark_positions, mrclam_frames
from sim.scenario import Scenario
from sim.world import World
from swarm.core.frames import Frame
from swarm.core.metrics import map_errors, nanmean
from swarm.core.motion import BicycleModel, MotionModel, UnicycleModel
from swarm.core.optimum import RobotTrack
from swarm.core.params import Params
from swarm.run.optimum_graph import SolveOptions
from swarm.run.optimum_solve import BatchResult, batch_map

OPTIMUM_METHODS = ("optimum", "optimum_solo", "optimum_anchored", "optimum_sightings")  # the blocks made here
METRIC_KEYS = ("landmark_rmse_m", "x_err_m", "y_err_m", "mean_err_m")

# A real robot: heavy-tailed range-bearing (Huber at the usual 95%-efficiency 1.345); a floor of
# 1 mm / 1e-4 rad of unmodelled motion per odometry factor (a stopped diff-drive's interval has
# rank 2; 1e-6 made iSAM2 report an indeterminate system on r1); iSAM2 relinearising less often
# (every landmark is seen by every robot, so each relinearisation touches the whole graph).
DATASET_OPTIONS = SolveOptions(odometry_floor=(1e-3, 1e-3, 1e-4), huber_k=1.345, isam_batch=200,
                               relinearize_threshold=0.1, relinearize_skip=10,
                               relative_tol=1e-8, absolute_tol=1e-8)


def honest_robots(scenario: Scenario, robots: Sequence[str] | None = None) -> list[str]:
    """Robots of ``scenario`` (or of ``robots``, in that order) that no ``scenario.faults`` entry names."""
    faulty = {f.robot for f in scenario.faults}
    return [r for r in (scenario.robot_ids() if robots is None else robots) if r not in faulty]


def scenario_frames(scenario: Scenario, seed: int) -> tuple[dict[str, list[Frame]], dict[str, np.ndarray]]:
    """(frames, true poses) of every robot of a simulated run.

    frames : robot -> its N frames in step order; true poses : robot -> (N + 1, 3) the true
    pose at the start and after each step [m, m, rad].
    """
    world = World(scenario, seed)
    frames = {r: [] for r in scenario.robot_ids()}
    poses = {r: [world.poses[r].copy()] for r in scenario.robot_ids()}
    while not world.done():
        for rid, frame in world.advance().items():
            frames[rid].append(frame)
            poses[rid].append(world.poses[rid].copy())
    return frames, {r: np.array(p) for r, p in poses.items()}


def robot_tracks(frames: Mapping[str, Sequence[Frame]], starts: Mapping[str, np.ndarray],
                 robots: Sequence[str] | None = None) -> list[RobotTrack]:
    """One RobotTrack per robot of ``robots`` (default: every robot of ``frames``, in its order)."""
    names = list(frames) if robots is None else robots
    return [RobotTrack(r, np.asarray(starts[r], float), list(frames[r])) for r in names]


def optimum_from_frames(frames: Mapping[str, Sequence[Frame]], starts: Mapping[str, np.ndarray],
                        params: Params, motion: MotionModel,
                        options: SolveOptions = SolveOptions()) -> dict:
    """{"optimum": BatchResult of all robots, "optimum_solo": {robot: BatchResult of it alone}}.

    frames : robot -> its frames in time order; starts : robot -> (3,) start pose.
    """
    tracks = robot_tracks(frames, starts)
    if not tracks:
        raise ValueError("the batch optimum needs at least one (honest) robot")
    solo = {tr.robot: batch_map([tr], params, motion, options) for tr in tracks}
    joint = solo[tracks[0].robot] if len(tracks) == 1 else batch_map(tracks, params, motion, options)
    return {"optimum": joint, "optimum_solo": solo}


def linked_robots(frames: Mapping[str, Sequence[Frame]], anchor: str, min_shared: int = 2) -> list[str]:
    """The robots (in ``frames`` order) joined to ``anchor`` through pairs that observed at least
    ``min_shared`` common landmark ids (two points fix a rigid 2-D transform)."""
    seen = {r: {int(j) for f in fs for j in f.ids} for r, fs in frames.items()}
    linked, todo = {anchor}, [anchor]
    while todo:
        a = todo.pop()
        for b in seen:
            if b not in linked and len(seen[a] & seen[b]) >= min_shared:
                linked.add(b)
                todo.append(b)
    return [r for r in frames if r in linked]


def optimum_anchored(frames: Mapping[str, Sequence[Frame]], starts: Mapping[str, np.ndarray],
                     params: Params, motion: MotionModel, options: SolveOptions = SolveOptions()) -> dict:
    """Unknown starts' floor: {robot: BatchResult with only that robot's start known}.

    The batch MAP in the frame of ``robot``'s true start, as ``--unknown-starts`` evaluates that
    robot's fused map: its graph holds the robots ``linked_robots`` to it (a robot sharing fewer
    landmarks has no frame the data can fix, and its free start would sit at its true value), whose
    starts are free (``SolveOptions.anchor``; the solver starts from the true starts, which chooses
    the basin, not the optimum). frames, starts : as ``optimum_from_frames``. No marginal
    covariances (``cov`` is None).
    """
    free = dataclasses.replace(options, marginals=False)
    out = {}
    for anchor in frames:
        tracks = robot_tracks(frames, starts, linked_robots(frames, anchor))
        out[anchor] = batch_map(tracks, params, motion, dataclasses.replace(free, anchor=anchor))
    return out


def scenario_problem(scenario: Scenario, seed: int, robots: Sequence[str] | None = None) -> tuple:
    """(frames, starts, params, motion) of simulated run (scenario, seed) over its honest robots (of
    ``robots``): the arguments of ``optimum_from_frames`` and ``optimum_anchored``, the world run once."""
    frames, _ = scenario_frames(scenario, seed)
    keep = honest_robots(scenario, robots)
    starts = {r.id: r.start for r in scenario.robots}
    return {r: frames[r] for r in keep}, starts, scenario.params, BicycleModel(scenario.params.wheelbase)


def optimum_for_scenario(scenario: Scenario, seed: int, robots: Sequence[str] | None = None,
                         options: SolveOptions = SolveOptions()) -> dict:
    """The batch optimum of simulated run (scenario, seed) over its honest robots (of ``robots``)."""
    return optimum_from_frames(*scenario_problem(scenario, seed, robots), options)


def dataset_frames(folder: str | Path, robots: Sequence[str] | None = None, t_end: float | None = None):
    """(frames, starts, true landmarks (M, 2) [m]) of an MRCLAM run, as its replay plan feeds the filters.

    frames : robot -> its frames in time order; starts : robot -> (3,) ground-truth start pose.
    """
    run = load_run(folder)
    robots = select_robots(run, robots)
    frames = {r: list(coalesce(mrclam_frames(run, r, t_end=t_end))) for r in robots}
    return frames, {r: initial_pose(run, r) for r in robots}, np.asarray(landmark_positions(run))


def optimum_for_dataset(folder: str | Path, robots: Sequence[str] | None = None, t_end: float | None = None,
                        params: Params = MRCLAM_PARAMS, options: SolveOptions = DATASET_OPTIONS) -> dict:
    """The batch optimum of an MRCLAM run folder (every robot is honest), unicycle model."""
    frames, starts, _ = dataset_frames(folder, robots, t_end)
    return optimum_from_frames(frames, starts, params, UnicycleModel(), options)


def metrics_block(result: BatchResult, truth: np.ndarray) -> dict:
    """A metrics.json method block of ``result``'s map against true landmarks (M, 2) [m]."""
    errs = map_errors(result.ids, result.xy, truth)
    block = {key: errs[key] for key in METRIC_KEYS}
    block.update(landmarks=errs["n"], solve_s=round(result.solve_s, 3))
    return block


def optimum_metrics(maps: dict, truth: np.ndarray) -> dict:
    """The metrics.json blocks of ``optimum_*`` 's result against true landmarks (M, 2) [m].

    "optimum": the joint map's errors; "optimum_solo": the errors averaged over robots (as the
    "fastslam2" block averages the local maps), with each robot's own block under "robots".
    """
    return {"optimum": metrics_block(maps["optimum"], truth),
            "optimum_solo": per_robot_block(maps["optimum_solo"], truth)}


def per_robot_block(per: Mapping[str, BatchResult], truth: np.ndarray) -> dict:
    """The errors of robot -> BatchResult averaged over robots, each robot's own block under "robots"
    (``optimum_solo``; ``optimum_anchored``, the floor of fused maps with unknown starts)."""
    blocks = {r: metrics_block(m, truth) for r, m in per.items()}
    return {**{key: nanmean([b[key] for b in blocks.values()]) for key in METRIC_KEYS}, "robots": blocks}
