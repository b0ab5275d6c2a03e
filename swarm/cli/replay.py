"""``cslam replay FILE.mcap [--swarm S] [--speed F]``: play a recording back into a swarm.

Every recorded published sample (frames, maps, fused maps, StepDone, CommGraph) is put
again, exact bytes, at F times the recorded pace (``--speed inf``: as fast as possible),
on its key with the swarm renamed to S if given. Unless ``--no-serve``, the replay also
answers Status / result / truth-log queries with the latest recorded replies and replays
the liveliness tokens, so ``cslam status`` and ``cslam view`` work on a replayed swarm.
Connection flags as every networked command (default: peer, multicast scouting).
A damaged file (``swarm.node.mcap_read``: not MCAP, cut short, corrupt) is one line and exit
code 2: before anything is published when its ends show it, else where the damage is met.
"""
from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from pathlib import Path

from protocol import keys
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import HelpFormatter
from swarm.cli.errors import UsageError
from swarm.cli.record import DEFAULT_WAIT_S, open_with_retry
from swarm.cli.zenoh_args import add_zenoh_args


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("replay", help="re-publish a recording (cslam record) into a swarm at its recorded pace",
                       description="Play a recording (cslam record) back into a swarm: every recorded published "
                                   "sample (frames, maps, fused maps, StepDone, CommGraph) is put again, exact "
                                   "bytes, at --speed times the recorded pace, on its key (the swarm renamed with "
                                   "--swarm). Unless --no-serve it also answers Status, result and truth-log "
                                   "queries with the latest recorded replies and replays the liveliness tokens, so "
                                   "`cslam status` and `cslam view` work on the replayed swarm.",
                       formatter_class=HelpFormatter)
    p.add_argument("recording", metavar="FILE.mcap", help="a recording made by cslam record")
    p.add_argument("--swarm", default=None, help="publish into this swarm (default: the recorded one)")
    p.add_argument("--speed", type=float, default=1.0, help="pace factor: 2 = twice as fast, inf = no waiting")
    p.add_argument("--no-serve", action="store_true",
                   help="publish samples only: no recorded query replies, no liveliness tokens")
    p.add_argument("--linger", type=float, default=0.0,
                   help="seconds to keep answering queries after the last message")
    p.add_argument("--wait", type=float, default=DEFAULT_WAIT_S, help="seconds to keep trying to open the session")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def _checked(args) -> None:
    from swarm.node.mcap_read import RecordingReadError, check  # noqa: PLC0415  lazy: the MCAP reader, ~25 ms

    if args.swarm is not None:
        try:
            keys.check_name(args.swarm, "swarm")
        except keys.BadName as exc:
            raise UsageError(str(exc)) from None
    if not args.speed > 0:
        raise UsageError("--speed must be > 0")
    if args.linger < 0:
        raise UsageError("--linger must be >= 0")
    if not Path(args.recording).is_file():
        raise UsageError(f"no recording {args.recording}")
    try:
        check(args.recording)
    except RecordingReadError as exc:
        raise UsageError(str(exc)) from None


def run(args) -> int:
    """Replay the file; 0 when it was played to the end, 1 if stopped early or no session."""
    from swarm.node.mcap_read import RecordingReadError  # noqa: PLC0415  lazy: as in ``_checked``
    from swarm.node.replay import ReplayConfig, Replayer  # noqa: PLC0415  lazy: the replayer, ~10 ms, `replay` only

    _checked(args)
    quiet_zenoh()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    def note(msg: str) -> None:
        print(f"cslam replay: {msg}", file=sys.stderr, flush=True)

    with contextlib.ExitStack() as stack:
        session = open_with_retry(args, args.wait, stack, note)
        if session is None:
            return 1
        cfg = ReplayConfig(args.swarm, args.speed, not args.no_serve, args.linger)
        player = Replayer(session, args.recording, cfg, stop)
        try:
            summary = player.run()
        except (ValueError, KeyError) as exc:  # damaged part way (RecordingReadError), or not one of ours
            what = str(exc) if isinstance(exc, RecordingReadError) else f"cannot replay {args.recording}: {exc!r}"
            raise UsageError(f"{what} (stopped after {player.summary.messages} messages)") from None
    note(f"{summary.messages} messages ({summary.payload_bytes} bytes) in {summary.wall_s:.1f} s, "
         f"{summary.answered} query replies")
    return 1 if stop.is_set() else 0
