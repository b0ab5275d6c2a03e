"""``cslam status``'s query: ask a swarm for liveliness and Status until every known node answered.

``collect`` asks, with consolidation NONE so replies stream in, for the robots' and the
world's liveliness tokens and for every Status queryable (``keys.status_all``). The nodes
it must hear from (``Collected.expected``) are the union of what any source says is
there: the liveliness tokens, the robots an answering robot or the world lists in
``peers_alive``, and the world if its token is there or a robot says ``world_alive``. A
node only remembered as lost (``extra.lost``, an old ``peer_map_age_s``) is not expected,
nor is an *unverified* robot (``Collected.unverified``: a token alone, no valid summary seen).
It stops as soon as every expected node has answered, or at the timeout. Whenever the
queries end short of that (a fresh session can miss routes and tokens), it asks again:
liveliness, and the Status keys of the nodes still missing (every key if none is known)
after a pause (``_RETRY_PAUSE_S``, doubling up to ``_RETRY_PAUSE_MAX_S``). Zenoh callbacks
only put replies on a queue; this thread decodes them.
"""
from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from protocol import keys
from protocol.codec import decode
from protocol.errors import ProtocolError
from protocol.messages import Status

_RETRY_PAUSE_S = 0.05  # before asking again when the queries ended without every expected node
_RETRY_PAUSE_MAX_S = 0.2  # the pause doubles up to this while the same nodes stay missing
WORLD = "world"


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
        """True if any node answered."""
        return self.world is not None or bool(self.robots)

    def listed_alive(self) -> dict[str, list[str]]:
        """Robot id -> the answering nodes (robots, ``world``) that list it in ``peers_alive``."""
        out: dict[str, list[str]] = {}
        sources = list(self.robots.values()) + ([self.world] if self.world is not None else [])
        for st in sources:
            for rid in st.peers_alive:
                out.setdefault(rid, []).append(st.id)
        return {r: sorted(v) for r, v in out.items()}

    def world_expected(self) -> bool:
        """The world's token is there, or an answering robot says the world is alive."""
        return self.world_token or any(st.extra.get("world_alive") is True for st in self.robots.values())

    def roster(self) -> set[str] | None:
        """The run's robots as the world states them (``extra.robots``); None until it answers."""
        names = self.world.extra.get("robots") if self.world is not None else None
        return set(names.split(",")) - {""} if isinstance(names, str) else None

    def unverified(self) -> list[str]:
        """Robots only a liveliness token (or the world's token-based ``peers_alive``) vouches for,
        that did not answer and that some answering node says are no peer yet: not in the world's
        roster, or listed ``unverified`` by an answering robot and in no robot's ``peers_alive``."""
        by_robots = {p for st in self.robots.values() for p in st.peers_alive}
        said = {p for st in self.robots.values() for p in str(st.extra.get("unverified", "")).split(",") if p}
        roster = self.roster()
        candidates = (self.alive_tokens | set(self.listed_alive())) - set(self.robots) - by_robots
        return sorted(r for r in candidates if (roster is not None and r not in roster) or r in said)

    def expected(self) -> set[str]:
        """Every node some source says is alive, minus the unverified robots: robot ids, plus ``world``."""
        nodes = (set(self.alive_tokens) | set(self.listed_alive())) - set(self.unverified())
        return nodes | ({WORLD} if self.world_expected() else set())

    def missing(self) -> list[str]:
        """Expected nodes that have not answered (sorted, ``world`` first)."""
        got = set(self.robots) | ({WORLD} if self.world is not None else set())
        gone = sorted(self.expected() - got)
        return ([WORLD] if WORLD in gone else []) + [n for n in gone if n != WORLD]

    def complete(self) -> bool:
        """Something answered and every expected node did."""
        return self.anything() and not self.missing()


def collect(session, swarm: str, timeout_s: float) -> Collected:
    """Ask ``session`` for liveliness and Status; stop when complete or at the deadline."""
    out = Collected()
    events: queue.Queue = queue.Queue()
    deadline = time.monotonic() + timeout_s
    pending: dict[str, int] = {}  # tag -> queries of that tag not yet ended

    def left() -> float:
        return max(0.01, deadline - time.monotonic())

    def ask(tag: str, key: str, liveliness: bool = False) -> None:
        handler = zenoh.handlers.Callback(lambda r: events.put((tag, _unpack(r))), lambda: events.put((tag, None)))
        if liveliness:
            session.liveliness().get(key, handler=handler, timeout=left())
        else:
            session.get(key, handler=handler, consolidation=zenoh.ConsolidationMode.NONE, timeout=left())
        pending[tag] = pending.get(tag, 0) + 1

    def ask_all() -> None:
        ask("robot_token", keys.alive_all(swarm), liveliness=True)
        ask("world_token", keys.world_alive(swarm), liveliness=True)
        missing = out.missing()
        if not missing:
            ask("status", keys.status_all(swarm))
        for node in missing:
            ask("status", keys.world_status(swarm) if node == WORLD else keys.status(swarm, node))

    ask_all()
    pause = _RETRY_PAUSE_S
    while time.monotonic() < deadline:
        try:
            tag, item = events.get(timeout=left())
        except queue.Empty:
            break
        if item is None:  # a query ended
            pending[tag] -= 1
        elif tag == "status":
            _take_status(out, swarm, *item)
        else:
            _take_token(out, swarm, tag, *item)
        if not pending.get("robot_token") and not pending.get("world_token") and out.complete():
            break
        if not any(pending.values()) and time.monotonic() + pause < deadline:
            time.sleep(pause)  # every query ended short of every expected node: ask again
            pause = min(2 * pause, _RETRY_PAUSE_MAX_S)
            ask_all()
    return out


def _unpack(reply) -> tuple[str | None, bytes | None]:
    """(key, payload) of an ok reply/sample, (None, None) for an error reply."""
    ok = getattr(reply, "ok", None)
    if ok is None:
        return None, None
    return str(ok.key_expr), ok.payload.to_bytes()


def _take_token(out: Collected, swarm: str, tag: str, key: str | None, _payload) -> None:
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
