"""``cslam status``'s query: ask a swarm at once for liveliness and Status, collect the replies.

``collect`` asks, with consolidation NONE so replies stream in, for the robots' and the
world's liveliness tokens and for every Status queryable (``keys.status_all``), and stops
at the timeout or as soon as every node known alive has answered (a query that ends early
without that is re-sent after ``_RETRY_PAUSE_S``, since a fresh session can miss routes).
Zenoh callbacks only put replies on a queue; this thread decodes them.
"""
from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field
from typing import Any

_RETRY_PAUSE_S = 0.05  # before re-sending a query that ended without every alive node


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
