"""``cslam up``'s command line (``add_parser``); the command itself is ``swarm.cli.up``."""
from __future__ import annotations

import argparse
from typing import Callable

from swarm.cli.common import (NODE_FUSION, HelpFormatter, add_feedback_arg, add_sightings_arg, add_swarm_args,
                              add_unknown_starts_arg, run_parent)
from swarm.core.peers import PEER_TTL_S
from swarm.node.config import MapWire, RobotConfig


def add_parser(sub, run: Callable) -> argparse.ArgumentParser:
    """Register the subcommand, ``run`` its entry point."""
    p = sub.add_parser("up", parents=[run_parent()],
                       help="start the world and every robot as processes on loopback, write the outputs",
                       description="Launch a whole swarm on this machine: one world process and one process "
                                   "per robot over Zenoh on tcp/127.0.0.1, follow it, collect every robot's "
                                   "results and write the outputs of `cslam simulate` (plus status.json, "
                                   "maps.npz, logs/). --pace lockstep reproduces `cslam simulate` bit for bit.",
                       formatter_class=HelpFormatter)
    add_swarm_args(p, default_swarm=None)
    add_feedback_arg(p)
    add_sightings_arg(p)
    add_unknown_starts_arg(p)
    p.add_argument("--map-wire", choices=[w.value for w in MapWire], default=RobotConfig.map_wire.value,
                   help="how robots publish their maps (cslam robot --map-wire): compact sends distinct "
                        "particle positions once and deltas (~90 instead of ~830 bytes per landmark)")
    p.add_argument("--out", default="out/up", help="output directory")
    p.add_argument("--fusion", default=NODE_FUSION, help="comma-separated fusion methods, 'all' or 'none'")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds (none: never)")
    p.add_argument("--optimum", action="store_true",
                   help="also compute the centralised batch optimum (GTSAM) once the run is collected")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="force the progress bar on/off (default: on a terminal)")
    p.add_argument("--state-dir", default=None, help="robots' checkpoint directory (default OUT/state)")
    p.add_argument("--checkpoint-every", type=int, default=RobotConfig.checkpoint_every,
                   help="steps between robot checkpoints")
    p.add_argument("--respawn", type=int, default=0, metavar="N",
                   help="restart robots that die before the end, at most N times in all")
    p.add_argument("--peer-ttl", type=float, default=PEER_TTL_S, help="robots' --peer-ttl [s]")
    p.add_argument("--secure", metavar="DIR", default=None,
                   help="run every node secured with the `cslam certs DIR` material (TLS + mTLS, "
                        "user/password, access control)")
    p.add_argument("--fault", action="append", default=[], metavar="RID=SPEC",
                   help="robot RID publishes corrupted maps (cslam robot --fault SPEC); repeatable")
    p.add_argument("--record", metavar="FILE.mcap", default=None,
                   help="record every message of the run (cslam record; read it with cslam evaluate / replay)")
    p.add_argument("--view", action="store_true",
                   help="watch the run live in a Rerun viewer (cslam view; needs a screen)")
    p.add_argument("--view-save", metavar="FILE.rrd", default=None, help="watch the run into a Rerun file instead")
    p.add_argument("--view-particles", action="store_true",
                   help="--view / --view-save: also log every particle's landmark positions (cslam view --particles)")
    p.add_argument("--chaos", action="append", default=[], metavar="SPEC",
                   help="inject a fault at a world step: kill:ROBOT@STEP, freeze:ROBOT@STEP+SECONDS, "
                        "restart:ROBOT@STEP, kill:world@STEP, restart:world@STEP; repeatable")
    p.add_argument("--lockstep-batch", type=int, default=None, metavar="STEPS",
                   help="lockstep: steps the world sends at once (default: cslam world's, 20; 1: one at a time)")
    p.add_argument("--robot-nice", type=int, default=0, metavar="N",
                   help="start every robot with cslam robot --nice N (lower priority than the world, the "
                        "swarm's clock): with more robots than cores, 10 keeps the world on schedule")
    p.set_defaults(run=run)
    return p
