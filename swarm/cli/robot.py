"""``cslam robot``: one robot process of the swarm (FastSLAM 2.0, map exchange, fusion)."""
from __future__ import annotations

import argparse


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    from protocol.transport import add_zenoh_args
    from swarm.node.config import add_run_args

    p = sub.add_parser("robot", help="run one robot: filter its frames, exchange and fuse maps over Zenoh")
    p.add_argument("--id", required=True, help="robot id (one of the scenario's robots)")
    add_run_args(p)
    p.add_argument("--publish-every", type=int, default=None, help="steps between map publications (default fuse_every)")
    p.add_argument("--fuse-every", type=int, default=None, help="steps between fusion rounds (default: scenario's, 40)")
    p.add_argument("--fusion", default="mp,tmp", help="comma-separated fusion methods or 'none' (default mp,tmp)")
    p.add_argument("--wait-peers", type=float, default=10.0,
                   help="lockstep: seconds a fusion round waits for the peers' maps (default 10)")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def config_from_args(args):
    """The RobotConfig of the command line (UsageError / ScenarioError on bad input)."""
    from swarm.cli.errors import UsageError
    from swarm.cli.simulate import parse_methods
    from swarm.node.config import RobotConfig, load_scenario, parse_pace

    sc = load_scenario(args.scenario, args.steps, args.fuse_every)
    ids = sc.robot_ids()
    if args.id not in ids:
        raise UsageError(f"robot {args.id!r} is not in scenario {sc.name} (robots: {', '.join(ids)})")
    fuse_every = sc.params.fuse_every
    publish_every = args.publish_every or fuse_every
    if publish_every < 1:
        raise UsageError("--publish-every must be >= 1")
    methods = tuple(parse_methods(args.fusion, len(ids) < 2))
    return RobotConfig(args.id, ids.index(args.id), sc, args.seed, args.swarm, methods, publish_every,
                       fuse_every, parse_pace(args.pace) is None, wait_peers_s=args.wait_peers)


def run(args) -> int:
    """Open the session and run the robot until the world leaves after the last step."""
    from protocol.transport import open_session, options_from_args, quiet_zenoh
    from swarm.cli.world import _on_signals
    from swarm.node.robot import RobotNode

    cfg = config_from_args(args)
    quiet_zenoh()
    with open_session(options_from_args(args)) as session:
        node = RobotNode(session, cfg)
        _on_signals(node.stop.set)
        return node.run()
