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
import signal
import sys
import threading
import time

DEFAULT_WAIT_S = 20.0


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    from swarm.cli.zenoh_args import add_zenoh_args

    p = sub.add_parser("record", help="record every message of a running swarm into an MCAP file")
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="the recording to write")
    p.add_argument("--swarm", default="cslam", help="swarm name (key prefix; default cslam)")
    p.add_argument("--timeout", type=float, default=None, help="stop after this many seconds (default: the run's end)")
    p.add_argument("--wait", type=float, default=DEFAULT_WAIT_S,
                   help=f"seconds to keep trying to open the session (default {DEFAULT_WAIT_S:g})")
    p.add_argument("--no-views", action="store_true", help="raw channels only (no JSON view channels for Foxglove)")
    g = p.add_argument_group("run (stored as metadata for cslam evaluate)")
    for flag, what in (("--scenario", "built-in name or JSON file"), ("--seed", "random seed"),
                       ("--steps", "step count override"), ("--fuse-every", "steps between fusion rounds"),
                       ("--dataset", "mrclam:DIR of a dataset run"), ("--duration", "dataset: seconds replayed"),
                       ("--robots", "dataset: robots run")):
        g.add_argument(flag, default=None, help=what)
    g.add_argument("--fault", action="append", default=[], metavar="RID=SPEC", help="as cslam up --fault")
    g.add_argument("--feedback", choices=("off", "ci"), default=None, help="the robots' --feedback")
    g.add_argument("--trust", choices=("on", "off"), default=None, help="the robots' --trust")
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
    from swarm.cli.status import _open_first, _session_options

    candidates = _session_options(args)
    deadline = time.monotonic() + wait_s
    while True:
        opened = _open_first(candidates, lambda _msg: None)
        if opened is not None:
            cm, session, _opts = opened
            stack.callback(cm.__exit__, None, None, None)
            return session
        if time.monotonic() > deadline:
            note(f"could not open a session within {wait_s:g} s")
            return None
        time.sleep(0.2)


def _checked(args) -> None:
    from protocol import keys
    from swarm.cli.errors import UsageError

    try:
        keys.check_name(args.swarm, "swarm")
    except keys.BadName as exc:
        raise UsageError(str(exc)) from None
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError("--timeout must be > 0")


def run(args) -> int:
    """Record; 0 if the run's results were collected, 1 otherwise (the file is valid either way)."""
    import contextlib

    from protocol.zruntime import quiet_zenoh
    from swarm.node.mcap_record import RUN_METADATA, RecordingWriter
    from swarm.node.recorder import RecordConfig, RunRecorder
    from swarm.report.files import OutputError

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
