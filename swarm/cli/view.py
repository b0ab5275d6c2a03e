"""``cslam view``: watch a running swarm (or a recording) in Rerun.

Per robot its estimated and true trajectories, landmark estimates with 2-sigma covariance
ellipses (``--particles``: every particle's landmarks too), fused maps, the true landmarks,
time series of landmark error per method, Neff, fusion round time, bytes/s in and out and
fusion weights, and joined / lost / rejoined / fault injected events
(``swarm.node.viewer_log``), on the timelines ``step`` and ``wall``. Where the data goes: a
Rerun viewer spawned by default (needs a screen), ``--web`` a web viewer served from this
process, ``--save FILE.rrd`` a file. Live (``swarm.node.viewer``): connects like ``cslam
status`` and stops when the world leaves (``--stay``: only on Ctrl-C / ``--timeout``).
``--recording FILE.mcap`` logs a ``cslam record`` file instead, without Zenoh; a damaged
one (``swarm.node.mcap_read``) is one line and exit code 2, and a ``--save`` file begun
before the damage showed is removed.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path

from protocol import keys
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import DEFAULT_SWARM, HelpFormatter
from swarm.cli.errors import UsageError
from swarm.cli.record import DEFAULT_WAIT_S, open_with_retry
from swarm.cli.zenoh_args import add_zenoh_args


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("view", help="watch a running swarm (or a recording) in the Rerun viewer",
                       description="Log a running swarm (or, with --recording, a `cslam record` file) to Rerun: "
                                   "per robot its estimated and true trajectories, landmark estimates with 2-sigma "
                                   "ellipses, fused maps, the true landmarks, time series of landmark error, Neff, "
                                   "fusion round time, traffic and fusion weights, and joined / lost / rejoined / "
                                   "fault injected events. Into a spawned Rerun viewer (needs a screen), a web "
                                   "viewer (--web) or a file (--save). Live it connects like `cslam status` and "
                                   "stops when the world leaves.",
                       formatter_class=HelpFormatter)
    p.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name (key prefix)")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="FILE.rrd", default=None, help="write a Rerun file instead of showing")
    sink.add_argument("--web", action="store_true", help="serve the Rerun web viewer from this process")
    p.add_argument("--web-port", type=int, default=0, help="--web: HTTP port (default: 0, a free one)")
    p.add_argument("--recording", metavar="FILE.mcap", default=None, help="log this recording instead of a live swarm")
    p.add_argument("--particles", action="store_true",
                   help="also log every particle's landmark positions (robots/R/landmarks/particles; large)")
    p.add_argument("--fault", action="append", default=[], metavar="RID=SPEC",
                   help="a robot's --fault (as cslam up --fault), logged as a 'fault injected' event "
                        "(cslam up --view passes its own; a recording's are read from it)")
    p.add_argument("--timeout", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--stay", action="store_true", help="keep going after the world leaves")
    p.add_argument("--wait", type=float, default=DEFAULT_WAIT_S, help="seconds to keep trying to open the session")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def _stream(args):
    """The Rerun recording stream with its sink (file, web viewer, or a spawned viewer)."""
    import rerun as rr  # noqa: PLC0415  lazy: rerun ~0.8 s, `view` only

    rec = rr.RecordingStream("cslam", recording_id=f"{args.swarm}")
    if args.save is not None:
        rec.save(args.save)
    elif args.web:
        url = rec.serve_grpc()
        rr.serve_web_viewer(web_port=args.web_port, open_browser=False, connect_to=url)
        print(f"cslam view: web viewer serving {url}", file=sys.stderr, flush=True)
    else:
        rec.spawn()
    return rec


def _close(rec, args) -> str | None:
    """Flush the stream (and close the file of ``--save``); the error text if the sink is gone."""
    try:
        rec.flush()
        if args.save is not None:
            rec.disconnect()  # closes the file with its footer
    except RuntimeError as exc:  # a spawned viewer that could not start (no screen) or was closed
        return str(exc).split(":")[0]
    return None


def _checked(args) -> None:
    try:
        keys.check_name(args.swarm, "swarm")
    except keys.BadName as exc:
        raise UsageError(str(exc)) from None
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError("--timeout must be > 0")
    if args.save is None and not args.web and sys.platform.startswith("linux") \
            and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("no screen for a Rerun viewer (DISPLAY unset): use --save FILE.rrd or --web")
    if args.recording is not None and not Path(args.recording).is_file():
        raise UsageError(f"no recording {args.recording}")
    if args.recording is not None:
        from swarm.node.mcap_read import RecordingReadError, check  # noqa: PLC0415  lazy: the MCAP reader, ~25 ms

        try:
            check(args.recording)
        except RecordingReadError as exc:
            raise UsageError(str(exc)) from None
    if args.save is not None and not Path(args.save).resolve().parent.is_dir():
        raise UsageError(f"cannot write {args.save}: no such directory")


def run(args) -> int:
    """Log the swarm (or recording) to Rerun; 0 if anything was logged, 1 if nothing was."""
    from swarm.node.mcap_read import RecordingReadError  # noqa: PLC0415  lazy: as in ``_checked``
    from swarm.node.viewer_log import SwarmView, feed_recording  # noqa: PLC0415  lazy: the viewer, ~20 ms, `view` only

    _checked(args)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    rec = _stream(args)
    view = SwarmView(rec, particles=args.particles)
    damaged = None
    try:
        n = feed_recording(view, args.recording, args.fault) if args.recording is not None else _live(args, view, stop)
    except RecordingReadError as exc:  # found part way through the file (check() saw its ends whole)
        damaged, n = exc, 0
    finally:
        lost = _close(rec, args)
    if damaged is not None:
        _drop_partial(args)
        raise UsageError(str(damaged))
    if lost:
        print(f"cslam view: the Rerun viewer went away ({lost}); without a screen use --save FILE.rrd or --web",
              file=sys.stderr, flush=True)
        return 1
    print(f"cslam view: {n} messages in (logged: {', '.join(f'{k} {v}' for k, v in sorted(view.counts.items()))})",
          file=sys.stderr, flush=True)
    if args.web:
        print("cslam view: still serving the web viewer; Ctrl-C to stop", file=sys.stderr, flush=True)
        stop.wait()
    return 0 if n else 1


def _drop_partial(args) -> None:
    """Remove the ``--save`` file of a recording that turned out damaged (it holds only a part)."""
    if args.save is not None:
        Path(args.save).unlink(missing_ok=True)


def _live(args, view, stop: threading.Event) -> int:
    from swarm.node.viewer import LiveViewer, ViewConfig  # noqa: PLC0415  lazy: as ``SwarmView`` in ``run``

    quiet_zenoh()
    with contextlib.ExitStack() as stack:
        session = open_with_retry(args, args.wait, stack,
                                  lambda m: print(f"cslam view: {m}", file=sys.stderr, flush=True))
        if session is None:
            return 0
        view.faults(args.fault, time.time_ns())
        cfg = ViewConfig(args.swarm, timeout_s=args.timeout, exit_with_world=not args.stay)
        return LiveViewer(session, view, cfg, stop).run()
