"""``cslam status``: a short-lived process that asks a running swarm for every node's Status.

How it finds the swarm (DESIGN.md section 5):

- with ``--connect`` endpoints and no ``--mode``: client mode, one endpoint at a time
  with a short ``transport/unicast/open_timeout`` (a frozen robot cannot stall it),
  moving on to the next endpoint when one fails to open;
- otherwise the mode given (default peer, multicast scouting unless disabled).

It then asks, all at once and with consolidation NONE so replies stream in:
liveliness of the robots (``keys.alive_all``) and of the world (``keys.world_alive``),
and the Status queryables (``keys.status_all`` covers every robot's key and the world's).
It stops at ``--timeout`` or as soon as every node known alive has answered (a query
that ends early without that is re-sent, since a fresh session can miss routes).

A robot that some answering robot still remembers (in its ``peers_alive`` or
``peer_map_age_s``) but that did not answer is listed with ``"alive": false``.
Exit code 0 if anything answered, 1 if nothing did. ``--json`` prints exactly one
JSON object on stdout (Zenoh's logging is kept on stderr by ``quiet_zenoh``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import queue
import sys
import time
from dataclasses import dataclass, field
from typing import Any

DEFAULT_SWARM = "cslam"  # the default of `cslam world` / `cslam robot` (swarm.node.config)
DEFAULT_TIMEOUT_S = 2.0
OPEN_TIMEOUT_MS = 500  # per endpoint, client mode
_RETRY_PAUSE_S = 0.05  # before re-sending a query that ended without every alive node


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    from protocol.transport import add_zenoh_args

    p = sub.add_parser("status", help="query a running swarm: every robot's and the world's status")
    p.add_argument("--swarm", default=DEFAULT_SWARM,
                   help=f"swarm name (key prefix; default {DEFAULT_SWARM}, as cslam world/robot)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                   help=f"seconds to wait for replies (default {DEFAULT_TIMEOUT_S:g})")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


@dataclass
class Collected:
    """What came back: the newest Status per robot, the world's, liveliness and skips."""

    robots: dict[str, Any] = field(default_factory=dict)  # id -> Status
    world: Any = None  # Status or None
    alive_tokens: set[str] = field(default_factory=set)  # robot ids with a liveliness token
    world_token: bool = False
    skipped_keys: set[str] = field(default_factory=set)  # keys whose replies were skipped
    errors: int = 0  # error replies from queryables
    endpoint: str | None = None  # the endpoint the client session opened through

    @property
    def skipped(self) -> int:
        """Sources (keys) whose replies failed to decode or did not match their key;
        counted once per key, since a query may be re-sent."""
        return len(self.skipped_keys)

    def anything(self) -> bool:
        return self.world is not None or bool(self.robots)


# ---------------------------------------------------------------- session


def _session_options(args) -> list:
    """The ZenohOptions to try in order (client: one per endpoint)."""
    from protocol.transport import TransportError, options_from_args
    from swarm.cli.errors import UsageError

    try:
        opts = options_from_args(args)
    except TransportError as exc:
        raise UsageError(str(exc)) from None
    if args.mode is None and opts.connect:
        return [dataclasses.replace(opts, mode="client", connect=(ep,), listen=(),
                                    open_timeout_ms=OPEN_TIMEOUT_MS) for ep in opts.connect]
    if opts.mode == "client":
        opts = dataclasses.replace(opts, open_timeout_ms=OPEN_TIMEOUT_MS)
    return [opts]


def _open_first(candidates: list, note):
    """Open the first session that works; returns (context manager, session, opts) or None."""
    from protocol.transport import TransportError, open_session

    for opts in candidates:
        cm = open_session(opts)
        try:
            session = cm.__enter__()
        except TransportError as exc:
            note(f"cannot open {opts.mode} session via {list(opts.connect) or 'scouting'}: "
                 f"{str(exc).split('!')[0]}")
            continue
        return cm, session, opts
    return None


# ---------------------------------------------------------------- querying


def collect(session, swarm: str, timeout_s: float) -> Collected:
    """Ask `session` for liveliness and Status; stop at the deadline or when complete."""
    import zenoh

    from protocol import keys

    out = Collected()
    events: queue.Queue = queue.Queue()
    deadline = time.monotonic() + timeout_s
    left = lambda: max(0.01, deadline - time.monotonic())  # noqa: E731

    def handler(tag: str):
        return zenoh.handlers.Callback(lambda r: events.put((tag, _unpack(r))),
                                       lambda: events.put((tag, None)))

    live = session.liveliness()
    live.get(keys.alive_all(swarm), handler=handler("robot_token"), timeout=left())
    live.get(keys.world_alive(swarm), handler=handler("world_token"), timeout=left())
    pending = {"robot_token", "world_token"}

    def ask_status() -> None:
        session.get(keys.status_all(swarm), handler=handler("status"),
                    consolidation=zenoh.ConsolidationMode.NONE, timeout=left())
        pending.add("status")

    ask_status()
    while True:
        now = time.monotonic()
        if now >= deadline:
            break
        try:
            tag, item = events.get(timeout=deadline - now)
        except queue.Empty:
            break
        if item is None:  # a query ended
            pending.discard(tag)
        elif tag == "status":
            _take_status(out, swarm, *item)
        else:
            _take_token(out, swarm, tag, *item)
        tokens_known = not (pending & {"robot_token", "world_token"})
        if tokens_known and _complete(out, "status" not in pending):
            break
        if "status" not in pending and time.monotonic() + _RETRY_PAUSE_S < deadline:
            time.sleep(_RETRY_PAUSE_S)  # ended early without every alive node: ask again
            ask_status()
    return out


def _unpack(reply) -> tuple[str | None, bytes | None]:
    """(key, payload) of an ok reply/sample, (None, None) for an error reply."""
    ok = getattr(reply, "ok", None)
    if ok is None:
        return None, None
    return str(ok.key_expr), ok.payload.to_bytes()


def _take_token(out: Collected, swarm: str, tag: str, key: str | None, _payload) -> None:
    from protocol import keys

    if key is None:
        return
    if tag == "world_token":
        out.world_token = True
        return
    try:
        out.alive_tokens.add(keys.robot_from_key(key, "alive", swarm))
    except keys.BadName:
        pass


def _take_status(out: Collected, swarm: str, key: str | None, payload: bytes | None) -> None:
    from protocol import keys
    from protocol.codec import decode
    from protocol.errors import ProtocolError
    from protocol.messages import Status

    if key is None:
        out.errors += 1
        return
    try:
        st = decode(payload, Status)
    except ProtocolError:
        out.skipped_keys.add(key)
        return
    if key == keys.world_status(swarm) and st.role == "world":
        if out.world is None or st.step >= out.world.step:
            out.world = st
        return
    try:
        rid = keys.robot_from_key(key, "status", swarm)
    except keys.BadName:
        rid = None
    if rid != st.id or st.role != "robot":  # answered on someone else's key
        out.skipped_keys.add(key)
        return
    old = out.robots.get(rid)
    if old is None or st.step >= old.step:
        out.robots[rid] = st


def _complete(out: Collected, query_ended: bool) -> bool:
    """Every node known alive has answered (and something answered).

    With no liveliness token at all, wait for the status query itself to end.
    """
    if not out.anything() or not (query_ended or out.alive_tokens or out.world_token):
        return False
    if out.world_token and out.world is None:
        return False
    return out.alive_tokens <= set(out.robots)


# ---------------------------------------------------------------- command


def run(args) -> int:
    """Query the swarm, print a table or one JSON object; 1 if nothing answered."""
    from protocol import keys
    from protocol.zruntime import quiet_zenoh
    from swarm.cli.errors import UsageError
    from swarm.cli.status_view import print_table, report

    quiet_zenoh()  # before any session: Zenoh's logging must never reach stdout
    try:
        keys.check_name(args.swarm, "swarm")
    except keys.BadName as exc:
        raise UsageError(str(exc)) from None
    if not args.timeout > 0:
        raise UsageError("--timeout must be > 0")

    def note(msg: str) -> None:
        print(f"cslam status: {msg}", file=sys.stderr)

    t0 = time.monotonic()
    out = Collected()
    opened = _open_first(_session_options(args), note)
    if opened is not None:
        cm, session, opts = opened
        try:
            out = collect(session, args.swarm, max(0.05, args.timeout - (time.monotonic() - t0)))
            out.endpoint = opts.connect[0] if opts.mode == "client" and opts.connect else None
        finally:
            cm.__exit__(None, None, None)
    took = time.monotonic() - t0
    if out.skipped:
        note(f"skipped {out.skipped} status repl{'y' if out.skipped == 1 else 'ies'} that failed to decode or did not match their key")
    if out.errors:
        note(f"{out.errors} error repl{'y' if out.errors == 1 else 'ies'} from queryables")
    doc = report(out)
    if args.json:
        sys.stdout.write(json.dumps(doc, sort_keys=False) + "\n")
        sys.stdout.flush()
    else:
        print_table(doc, args.swarm, took)
    if not out.anything():
        note(f"nothing answered in swarm {args.swarm!r} within {args.timeout:g} s")
        return 1
    return 0
