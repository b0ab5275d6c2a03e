"""``cslam world``: the world process (simulated vehicles and sensors) of a swarm run."""
from __future__ import annotations

import argparse

from protocol.transport import open_session, prepare_process
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import HelpFormatter, add_swarm_args, dataset_plan, on_signals, parse_pace, run_parent, scenario
from swarm.cli.errors import UsageError
from swarm.cli.zenoh_args import add_zenoh_args, options_from_args
from swarm.node.config import WorldConfig


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("world", parents=[run_parent()], help="run the world process of a swarm",
                       description="The world process: simulates the vehicles and sensors of a scenario (or "
                                   "replays a dataset), publishes every robot's frames over Zenoh and keeps "
                                   "them in an archive robots can query.",
                       formatter_class=HelpFormatter)
    add_swarm_args(p)
    p.add_argument("--wait-robots", type=float, default=WorldConfig.wait_robots_s,
                   help="seconds to wait for every robot")
    p.add_argument("--step-timeout", type=float, default=WorldConfig.step_timeout_s,
                   help="lockstep: seconds to wait for the robots' StepDone before going on")
    p.add_argument("--linger", type=float, default=WorldConfig.linger_s,
                   help="seconds to keep serving truth/archive after the last step")
    p.add_argument("--resume", action="store_true",
                   help="restart of a lost world: ask the live robots their steps, re-simulate (deterministic "
                        "for the scenario and seed, or the dataset) up to the furthest one and go on from there")
    p.add_argument("--resume-wait", type=float, default=WorldConfig.resume_wait_s,
                   help="--resume: seconds to wait for every live robot's status")
    p.add_argument("--burst", type=float, default=WorldConfig.burst_s,
                   help="paced runs: publish the frames of this many seconds of world time at once (robots "
                        "wake a few times a second instead of every step, and get each burst as one message; a frame "
                        "leaves at most this late); "
                        "0: every step on its own")
    p.add_argument("--lockstep-batch", type=int, default=WorldConfig.lockstep_batch, metavar="STEPS",
                   help="lockstep: send this many steps at once (one message per robot) and make the next while "
                        "the robots filter them; the world waits for a batch's StepDones before sending the one "
                        "after (1: one step at a time, still one ahead)")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def run(args) -> int:
    """Open the session and run the world; 0 after the last step, 1 if the robots never came."""
    from sim.dataset_world import DatasetWorld  # noqa: PLC0415  lazy: ~10 ms (+ sim.replay), `world` only
    from swarm.node.world import WorldNode  # noqa: PLC0415  lazy: the world node, ~70 ms, `world` only

    source = DatasetWorld(dataset_plan(args)) if args.dataset is not None else None
    sc = source.scenario if source is not None else scenario(args)
    if min(args.wait_robots, args.step_timeout, args.linger, args.resume_wait, args.burst) < 0:
        raise UsageError("--wait-robots, --step-timeout, --linger, --resume-wait and --burst must be >= 0")
    if args.lockstep_batch < 1:
        raise UsageError(f"--lockstep-batch must be >= 1, got {args.lockstep_batch}")
    cfg = WorldConfig(sc, args.seed, args.swarm, parse_pace(args.pace), args.wait_robots,
                      args.step_timeout, args.linger, args.resume, args.resume_wait, source, args.burst,
                      args.lockstep_batch)
    quiet_zenoh()
    prepare_process()
    with open_session(options_from_args(args)) as session:
        node = WorldNode(session, cfg)
        on_signals(node.stop.set)
        return node.run()
