"""``cslam record``: keep every message of a running swarm in an MCAP file (``swarm.node.recorder``).

Connects like ``cslam status`` (``--connect`` without ``--mode``: client mode through the
first endpoint that opens, retried until ``--wait``; else the mode given), records until
the world's liveliness token goes (or ``--timeout``, Ctrl-C, SIGTERM) and finishes the
file in every case. The run flags (``--scenario``, ``--seed``, ...) are not used to
record: they are stored in the file's ``cslam.run`` metadata so that ``cslam evaluate``
needs nothing but the file; give the ones ``cslam up`` was given (``--feedback`` /
``--trust`` are the robots' flags, which metrics.json reports).
"""
from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time

from protocol import keys
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import DEFAULT_SWARM, ROBOTS_METAVAR, SCENARIO_HELP, HelpFormatter
from swarm.cli.errors import UsageError
from swarm.cli.status import open_first, session_options
from swarm.cli.zenoh_args import add_zenoh_args
from swarm.core.feedback import Feedback
from swarm.report.files import OutputError

DEFAULT_WAIT_S = 20.0


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("record", help="record every message of a running swarm into an MCAP file",
                       description="Keep every message of a running swarm (frames, maps, fused maps, StepDone, "
                                   "CommGraph, liveliness, and the replies to its own Status, truth and result "
                                   "queries) in an MCAP file, until the world leaves (or --timeout, Ctrl-C); the "
                                   "file is finished in every case. The run flags are only stored in the file "
                                   "(metadata cslam.run) so that `cslam evaluate FILE` needs nothing else: give "
                                   "the ones `cslam up` was given. Connects like `cslam status`.",
                       formatter_class=HelpFormatter)
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="the recording to write")
    p.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name (key prefix)")
    p.add_argument("--timeout", type=float, default=None, help="stop after this many seconds (default: the run's end)")
    p.add_argument("--wait", type=float, default=DEFAULT_WAIT_S, help="seconds to keep trying to open the session")
    p.add_argument("--no-views", action="store_true", help="raw channels only (no JSON view channels for Foxglove)")
    g = p.add_argument_group("run (stored as metadata for cslam evaluate)")
    for flag, what, metavar in (("--scenario", SCENARIO_HELP, None), ("--seed", "random seed", None),
                                ("--steps", "step count override", None),
                                ("--fuse-every", "steps between fusion rounds", None),
                                ("--dataset", "the dataset of a dataset run", "mrclam:DIR"),
                                ("--duration", "dataset: seconds replayed", None),
                                ("--robots", "dataset: robots run", ROBOTS_METAVAR)):
        g.add_argument(flag, default=None, metavar=metavar, help=f"{what} (default: not stored)")
    g.add_argument("--fault", action="append", default=[], metavar="RID=SPEC",
                   help="as cslam up --fault; repeatable (default: none stored)")
    g.add_argument("--feedback", choices=[f.value for f in Feedback], default=None,
                   help="the robots' --feedback (default: not stored)")
    g.add_argument("--trust", choices=("on", "off"), default=None, help="the robots' --trust (default: not stored)")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def run_metadata(args) -> dict:
    """The ``cslam.run`` metadata of the recording (strings; flags not given are left out)."""
    meta = {"swarm": args.swarm, "recorded_at_ns": time.time_ns()}
    for name in ("scenario", "seed", "steps", "fuse_every", "dataset", "duration", "robots", "feedback", "trust"):
        meta[name] = getattr(args, name)
    if args.fault:
        meta["faults"] = ";".join(args.fault)
    return meta


def open_with_retry(args, wait_s: float, stack, note):
    """A session opened like ``cslam status`` does, retried until ``wait_s`` [s]; None if it never opens."""
    candidates = session_options(args)
    deadline = time.monotonic() + wait_s
    while True:
        opened = open_first(candidates, lambda _msg: None)
        if opened is not None:
            cm, session, _opts = opened
            stack.callback(cm.__exit__, None, None, None)
            return session
        if time.monotonic() > deadline:
            note(f"could not open a session within {wait_s:g} s")
            return None
        time.sleep(0.2)


def _checked(args) -> None:
    try:
        keys.check_name(args.swarm, "swarm")
    except keys.BadName as exc:
        raise UsageError(str(exc)) from None
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError("--timeout must be > 0")


def run(args) -> int:
    """Record; 0 if the run's results were collected, 1 otherwise (the file is valid either way)."""
    from swarm.node.mcap_record import RUN_METADATA, RecordingWriter  # noqa: PLC0415  lazy: the MCAP layout, ~10 ms
    from swarm.node.recorder import RecordConfig, RunRecorder  # noqa: PLC0415  lazy: the recorder, ~20 ms, `record` only

    _checked(args)
    quiet_zenoh()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    def note(msg: str) -> None:
        print(f"cslam record: {msg}", file=sys.stderr, flush=True)

    try:
        writer = RecordingWriter(args.out)
    except OSError as exc:
        raise OutputError(f"cannot write {args.out}: {exc}") from None
    with contextlib.ExitStack() as stack:
        stack.callback(writer.close)  # runs last: the file is finished whatever happens
        writer.metadata(RUN_METADATA, run_metadata(args))
        session = open_with_retry(args, args.wait, stack, note)
        if session is None:
            return 1
        cfg = RecordConfig(args.swarm, views=not args.no_views, timeout_s=args.timeout)
        summary = RunRecorder(session, writer, cfg, stop).run()
    note(f"{summary.messages} messages, {summary.payload_bytes} bytes of data in {summary.wall_s:.1f} s -> {args.out}")
    return 0 if summary.collected else 1
