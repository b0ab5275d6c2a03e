"""``cslam status``: a short-lived process that asks a running swarm for every node's Status.

Which swarm, and how to reach it (docs/zenoh-notes.md):

- no ``--connect``, ``--mode`` or ``--zenoh-config``: the swarms ``cslam up`` runs on this
  machine leave a registry file (``swarm.node.registry``). With no ``--swarm`` and exactly
  one running, that one; with ``--swarm NAME``, that one if registered; several and no
  ``--swarm`` is a usage error naming them. The registered endpoints (the world's first)
  are then used as below, with the registered ``--secure`` material. Otherwise the swarm
  is ``--swarm`` (default ``cslam``) found by multicast scouting in peer mode;
- with ``--connect`` endpoints and no ``--mode``: client mode, one endpoint at a time with a
  short ``transport/unicast/open_timeout`` (a frozen robot cannot stall it), moving on to
  the next endpoint when one cannot be reached; a malformed endpoint is bad input (exit 2);
- otherwise the mode given (default peer, multicast scouting unless disabled).

It then asks (``swarm.cli.status_collect``) for liveliness and every Status, until every
node some source says is alive has answered or ``--timeout`` passed. A robot that did not
answer is listed as ``silent`` (liveliness or a peer says it is alive), ``lost`` (only
remembered) or ``unverified`` (a token alone: not waited for, the JSON's ``unverified``).
Exit code 0 if every such node answered, 3 if some did not (the JSON's
``missing``), 1 if nothing answered. ``--json`` prints exactly one JSON object on stdout
(Zenoh's logging is kept on stderr by ``quiet_zenoh``). ``--watch`` keeps one session and
redraws the table in place every ``--interval`` seconds until Ctrl-C (exit 0).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
import time

from protocol import keys
from protocol.transport import ErrorCause, TransportError, check_endpoint, open_session
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import DEFAULT_SWARM, HelpFormatter
from swarm.cli.errors import UsageError
from swarm.cli.status_collect import Collected, collect
from swarm.cli.status_view import console, print_table, render, report
from swarm.cli.zenoh_args import add_zenoh_args, options_from_args
from swarm.node import registry

DEFAULT_TIMEOUT_S = 2.0
OPEN_TIMEOUT_MS = 500  # per endpoint, client mode
EXIT_INCOMPLETE = 3


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("status", help="query a running swarm: every robot's and the world's status",
                       description="Ask a running swarm for every node's Status (the world's and each robot's: "
                                   "step, landmarks, Neff, peers and their map ages, checkpoints) and print a "
                                   "table, or one JSON object with --json. The swarm is the one `cslam up` runs on "
                                   "this machine (its registry), else --swarm found by multicast scouting, or "
                                   "reached through --connect endpoints (client mode, one at a time). Exit code 0: "
                                   "every node answered; 3: some did not; 1: nothing answered.",
                       formatter_class=HelpFormatter)
    p.add_argument("--swarm", default=None,
                   help=f"swarm name (key prefix; default: the one `cslam up` runs here, else {DEFAULT_SWARM})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="seconds to wait for replies")
    p.add_argument("--watch", action="store_true", help="redraw the table in place until Ctrl-C")
    p.add_argument("--interval", type=float, default=1.0, help="--watch: seconds between refreshes")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


# ---------------------------------------------------------------- which swarm, which session


def resolve_swarm(args) -> None:
    """Fill ``args.swarm`` (and, from the registry, ``connect``/``secure``) as the module docstring says."""
    explicit = bool(args.connect) or args.mode is not None or args.zenoh_config is not None
    if explicit:
        if args.swarm is None:
            owner = [e for e in registry.running() if set(args.connect) & set(e.endpoints.values())]
            args.swarm = owner[0].swarm if len(owner) == 1 else DEFAULT_SWARM
        return
    entry = registry.lookup(args.swarm) if args.swarm is not None else None
    if args.swarm is None:
        found = registry.running()
        if len(found) > 1:
            raise UsageError(f"{len(found)} swarms are running here ({', '.join(e.swarm for e in found)}); "
                             "choose one with --swarm NAME")
        entry = found[0] if found else None
    if entry is None:
        args.swarm = args.swarm or DEFAULT_SWARM
        return
    args.swarm, args.connect = entry.swarm, entry.ordered_endpoints()
    args.no_multicast_scouting = True
    if args.secure is None:
        args.secure = entry.secure


def session_options(args) -> list:
    """The ZenohOptions to try in order (client: one per endpoint); UsageError on bad input."""
    try:
        opts = options_from_args(args)
        for ep in opts.connect:
            check_endpoint(ep, "connect")
    except TransportError as exc:
        raise UsageError(str(exc)) from None
    if args.mode is None and opts.connect:
        return [dataclasses.replace(opts, mode="client", connect=(ep,), listen=(),
                                    open_timeout_ms=OPEN_TIMEOUT_MS) for ep in opts.connect]
    if opts.mode == "client":
        opts = dataclasses.replace(opts, open_timeout_ms=OPEN_TIMEOUT_MS)
    return [opts]


def open_first(candidates: list, note):
    """Open the first session that works; returns (context manager, session, opts) or None.

    An endpoint that cannot be reached is noted and skipped; bad input raises UsageError."""
    for opts in candidates:
        cm = open_session(opts)
        try:
            session = cm.__enter__()
        except TransportError as exc:
            if exc.cause is ErrorCause.BAD_INPUT:
                raise UsageError(str(exc)) from None
            note(f"cannot open {opts.mode} session via {list(opts.connect) or 'scouting'}: {exc}")
            continue
        return cm, session, opts
    return None


# ---------------------------------------------------------------- command


def _check(args) -> None:
    try:
        keys.check_name(args.swarm, "swarm")
    except keys.BadName as exc:
        raise UsageError(str(exc)) from None
    if not args.timeout > 0 or not args.interval > 0:
        raise UsageError("--timeout and --interval must be > 0")
    if args.watch and args.json:
        raise UsageError("--watch redraws the table; use --json without --watch")


def _note(msg: str) -> None:
    print(f"cslam status: {msg}", file=sys.stderr)


def run(args) -> int:
    """Query the swarm, print a table or one JSON object; 0 complete, 3 incomplete, 1 nothing."""
    quiet_zenoh()  # before any session: Zenoh's logging must never reach stdout
    resolve_swarm(args)
    _check(args)
    t0 = time.monotonic()
    opened = open_first(session_options(args), _note)
    if opened is None:
        return _finish(args, _empty(), time.monotonic() - t0)
    cm, session, opts = opened
    try:
        if args.watch:
            return _watch(args, session)
        out = _ask(args, session, opts, t0)
    finally:
        cm.__exit__(None, None, None)
    return _finish(args, out, time.monotonic() - t0)


def _empty():
    return Collected()


def _ask(args, session, opts, t0: float):
    out = collect(session, args.swarm, max(0.05, args.timeout - (time.monotonic() - t0)))
    out.endpoint = opts.connect[0] if opts.mode == "client" and opts.connect else None
    return out


def _finish(args, out, took: float) -> int:
    """Print the answer; the exit code (0 complete, 3 incomplete, 1 nothing answered)."""
    if out.skipped:
        _note(f"skipped {out.skipped} status repl{'y' if out.skipped == 1 else 'ies'} that failed to decode "
              "or did not match their key")
    if out.errors:
        _note(f"{out.errors} error repl{'y' if out.errors == 1 else 'ies'} from queryables")
    doc = report(out)
    if args.json:
        sys.stdout.write(json.dumps(doc, sort_keys=False) + "\n")
        sys.stdout.flush()
    else:
        print_table(doc, args.swarm, took)
    if not out.anything():
        _note(f"nothing answered in swarm {args.swarm!r} within {args.timeout:g} s")
        return 1
    if doc["missing"]:
        _note(f"incomplete: {', '.join(doc['missing'])} did not answer within {args.timeout:g} s")
        return EXIT_INCOMPLETE
    return 0


def _watch(args, session) -> int:
    """Redraw the table in place every ``--interval`` s on one session until Ctrl-C (exit 0).

    Ctrl-C only sets a flag (the handler is restored on return): the loop stops between two
    queries, never with a KeyboardInterrupt raised inside a Zenoh call, and the session closes
    at most one ``--timeout`` later.
    """
    from rich.live import Live  # lazy: rich ~0.1 s, only for --watch

    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        with Live(console=console(), auto_refresh=False, transient=False) as live:
            while not stop.is_set():
                t0 = time.monotonic()
                out = collect(session, args.swarm, args.timeout)
                live.update(render(report(out), args.swarm, time.monotonic() - t0), refresh=True)
                stop.wait(max(0.0, args.interval - (time.monotonic() - t0)))
    finally:
        signal.signal(signal.SIGINT, previous)
    return 0
