"""``cslam robot``: one robot process of the swarm (FastSLAM 2.0, map exchange, fusion).

Failure handling (see also ``swarm.node.robot``):

- **Peer loss.** A peer's liveliness token goes within milliseconds of a SIGKILL or a
  clean exit, and after the link lease (``--lease-ms``, 2000 ms by default; every node
  needs it) when the peer hangs (SIGSTOP) or its link is cut. The peer is then listed in
  the status' ``extra.lost``, leaves ``peers_alive``, and its ``peer_map_age_s`` keeps
  growing. Its last map is still fused until ``--peer-ttl`` seconds after it was received
  (default ``swarm.core.peers.PEER_TTL_S``), then it is left out. In lockstep a lost peer
  is never waited for.
- **Restart.** With ``--state-dir`` the robot checkpoints atomically every
  ``--checkpoint-every`` steps and on SIGTERM/SIGINT. ``--resume`` restores the checkpoint,
  asks the world's archive for every frame after it, replays them in order (same rng
  state, same frames: the same local map bit for bit) and rejoins; its map seq continues
  from the checkpoint and peers reset its seq history when its token reappears.
- **World loss.** The robot keeps its maps and answers status/result queries (status
  ``extra.world_alive`` false) and goes on when a world comes back (``cslam world --resume``).
  It gives up with exit code 1 after ``--world-timeout`` seconds without a world.
- **Rejoin.** Stuck for ``--stall-timeout`` seconds behind missing frames that the archive
  does not send (frames after them keep arriving), with the world lost that long while a
  liveliness query still finds its token, or on SIGUSR1, the robot closes its Zenoh
  session and opens a new one, keeping its state in memory; it then catches up from the
  archive as after ``--resume`` (``swarm.node.rejoin``; status ``extra.rejoins``).
- **Faults.** ``--fault offset:DX,DY``, ``noise:SIGMA``, ``drift:VX,VY`` (m per step) or
  ``rotate:ANGLE,CX,CY`` (rad about a point; each optionally ``@FROM_STEP``) corrupts
  the maps it publishes exactly as ``cslam simulate`` does (default: the scenario's faults);
  noise takes the true landmarks from the world's truth queryable.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import threading

from protocol.transport import open_session, prepare_process
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import (NODE_FUSION, HelpFormatter, add_feedback_arg, add_sightings_arg, add_swarm_args,
                              add_unknown_starts_arg, check_sightings, dataset_plan, on_signals, parse_fault,
                              parse_methods, parse_pace, run_parent, scenario, with_fault)
from swarm.cli.errors import UsageError
from swarm.cli.zenoh_args import add_zenoh_args, options_from_args
from swarm.core.fusion.association import Association
from swarm.core.peers import PEER_TTL_S
from swarm.node.checkpoint import CheckpointError
from swarm.node.config import MapWire, RobotConfig
from swarm.node.rejoin import run_rejoining


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("robot", parents=[run_parent()], help="run one robot process of a swarm",
                       description="One robot process: FastSLAM 2.0 on the frames the world sends, map "
                                   "exchange and fusion with its peers over Zenoh, status and result queryables.",
                       formatter_class=HelpFormatter)
    p.add_argument("--id", required=True, help="robot id (one of the scenario's robots)")
    add_swarm_args(p)
    p.add_argument("--publish-every", type=int, default=None,
                   help="steps between map publications between rounds (default: only at rounds)")
    p.add_argument("--fusion", default=NODE_FUSION, help="comma-separated fusion methods, 'all' or 'none'")
    p.add_argument("--association", choices=[a.value for a in Association], default=Association.ID.value,
                   help="cross-robot landmark association")
    add_feedback_arg(p)
    add_sightings_arg(p)
    add_unknown_starts_arg(p)
    p.add_argument("--map-wire", choices=[w.value for w in MapWire], default=MapWire.SUMMARY.value,
                   help="compact: distinct particle positions once and deltas on the last full map "
                        "(~90 instead of ~830 bytes per landmark; protocol/delta.py)")
    p.add_argument("--wait-peers", type=float, default=RobotConfig.wait_peers_s,
                   help="lockstep: seconds a fusion round waits for the peers' maps")
    p.add_argument("--peer-ttl", type=float, default=PEER_TTL_S,
                   help="seconds a lost peer's last map is still fused after it was received")
    p.add_argument("--state-dir", default=None, help="directory of this robot's checkpoints (none: no checkpoints)")
    p.add_argument("--checkpoint-every", type=int, default=RobotConfig.checkpoint_every,
                   help="steps between checkpoints with --state-dir (0: only on SIGTERM)")
    p.add_argument("--resume", action="store_true", help="restore the checkpoint in --state-dir and catch up")
    p.add_argument("--world-timeout", type=float, default=RobotConfig.world_timeout_s,
                   help="seconds to wait for a lost world before exiting 1")
    p.add_argument("--stall-timeout", type=float, default=RobotConfig.stall_s,
                   help="seconds stuck behind missing frames the archive does not send before the robot "
                        "rejoins on a new Zenoh session, keeping its state (0: never)")
    p.add_argument("--fault", default=None, metavar="SPEC",
                   help="publish corrupted maps: offset:DX,DY, noise:SIGMA, drift:VX,VY [m/step] or "
                        "rotate:ANGLE,CX,CY [rad, m, m], optionally @FROM_STEP "
                        "(default: the scenario's faults)")
    p.add_argument("--nice", type=int, default=0, metavar="N",
                   help="lower this robot's CPU priority by N nice levels, every thread: with many "
                        "robots on few cores the world, the swarm's clock, then gets a core when its step is due")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def config_from_args(args):
    """The RobotConfig of the command line (UsageError / ScenarioError on bad input)."""
    from swarm.run.setup import dataset_core, scenario_core  # noqa: PLC0415  lazy: the core, ~70 ms, `robot` only

    pace = parse_pace(args.pace)
    p = dataset_plan(args) if args.dataset is not None else None
    sc = p.scenario if p is not None else scenario(args)
    ids = sc.robot_ids()
    if args.id not in ids:
        raise UsageError(f"robot {args.id!r} is not in scenario {sc.name} (robots: {', '.join(ids)})")
    if args.fault:
        sc = with_fault(sc, parse_fault(args.id, args.fault))
    if args.publish_every is not None and args.publish_every < 1:
        raise UsageError("--publish-every must be >= 1")
    if args.resume and not args.state_dir:
        raise UsageError("--resume needs --state-dir")
    if not 0 <= args.nice <= 19:
        raise UsageError(f"--nice must be 0..19 (lower priority only), got {args.nice}")
    if min(args.checkpoint_every, args.peer_ttl, args.stall_timeout, args.wait_peers, args.world_timeout) < 0:
        raise UsageError("--checkpoint-every, --peer-ttl, --stall-timeout, --wait-peers and --world-timeout "
                         "must be >= 0")
    methods = parse_methods(args.fusion, sc, args.association if p is None else "id")
    check_sightings(args.sightings, sc.known_starts, methods)
    i = ids.index(args.id)
    if p is not None:
        core = dataset_core(dataclasses.replace(p, scenario=sc), i, args.seed, methods, peer_ttl_s=args.peer_ttl,
                            feedback=args.feedback, trust=args.trust == "on", sightings=args.sightings)
        sc = dataclasses.replace(sc, steps=core.schedule.frames)  # our frames, numbered 1..N
    else:
        core = scenario_core(sc, i, args.seed, methods, association=args.association,
                             publish_every=args.publish_every or 0, peer_ttl_s=args.peer_ttl, feedback=args.feedback,
                             trust=args.trust == "on", sightings=args.sightings)
    return RobotConfig(core, sc, args.swarm, pace, wait_peers_s=args.wait_peers,
                       state_dir=args.state_dir, checkpoint_every=args.checkpoint_every, resume=args.resume,
                       world_timeout_s=args.world_timeout, stall_s=args.stall_timeout,
                       map_wire=MapWire(args.map_wire))


def lower_priority(n: int) -> None:
    """Lower every thread of this process by ``n`` nice levels (at most to 19). On Linux nice is per
    thread and a new thread inherits its creator's, so the threads started later follow; the ones
    already there (numpy's BLAS worker) are set one by one."""
    if n <= 0:
        return
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
    for tid in tids:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + n))


SLOW_KERNELS_S = 3.0  # [s] loading the cached kernels takes ~1 s; more means they were compiled


def load_kernels(robot: str) -> None:
    """Load (or, on a cold cache, compile) the filter's and the fusion's compiled kernels before the
    session opens: the world waits for our liveliness token, so the ~1 s this takes no longer puts
    the robot behind a realtime world at its first frame (it did, 1-3 s, and more with many robots).
    Says so on stderr only when it took long (a cold cache: ``python -m swarm.core.warm`` fills it)."""
    from swarm.core.warm import warm  # noqa: PLC0415  lazy: numba, the robot only

    took = warm()
    if took > SLOW_KERNELS_S:
        print(f"cslam robot {robot}: compiled kernels in {took:.1f} s (cold cache)", file=sys.stderr, flush=True)


def run(args) -> int:
    """Open the session and run the robot until the world leaves after the last step."""
    from swarm.node.robot import RobotNode  # noqa: PLC0415  lazy: the robot node and its core, ~150 ms

    cfg = config_from_args(args)
    lower_priority(args.nice)
    quiet_zenoh()
    prepare_process()
    load_kernels(cfg.core.robot)

    def make_node(session, state):
        try:
            return RobotNode(session, cfg, restore=state)
        except CheckpointError as exc:
            raise UsageError(str(exc)) from None

    term = threading.Event()

    def stop_on_signals(node) -> None:
        on_signals(lambda: (term.set(), node.stop.set()))

    return run_rejoining(lambda: open_session(options_from_args(args)), make_node, stop_on_signals,
                         lambda text: print(f"cslam robot {cfg.robot}: {text}", file=sys.stderr, flush=True),
                         terminated=term.is_set)
