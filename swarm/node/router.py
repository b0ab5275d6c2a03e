"""A site's Zenoh router (``cslam router``): routes between the site's robots and other sites.

The session is opened in router mode by the CLI (zenoh-python routes like ``zenohd``, no
binary needed; docs/multisite.md). Robots of a site are peers of each other and of their
router; routers link to each other. This node adds what the swarm needs on top:

- a liveliness token ``protocol.router_keys.router_alive`` (the site's router is up);
- a status queryable ``protocol.router_keys.router_status`` answering a JSON
  :class:`RouterStatus`: its Zenoh id, the routers, peers and clients it has a transport
  to (``session.info.transports()``), and the swarm members whose liveliness tokens it
  sees (robots, world, routers);
- a line on stderr whenever a transport comes or goes.

Callbacks only enqueue; the ``run`` loop replies and reads ``session.info``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import zenoh

from protocol import keys
from protocol import router_keys as rk

POLL_S = 0.2  # loop tick: query latency bound and stop reaction time
TOPOLOGY_EVERY_S = 0.5  # how often the transports are read (and changes logged)
MAX_STATUS_BYTES = 1 << 16  # a reply larger than this is not a router status


class LinkKind(str, Enum):
    """What a transport of the router leads to (Zenoh's ``whatami``)."""

    ROUTER = "router"
    PEER = "peer"
    CLIENT = "client"


@dataclass(frozen=True)
class RouterConfig:
    """router : this router's id (the site's name); swarm : the swarm it serves."""

    router: str
    swarm: str = "cslam"

    def __post_init__(self) -> None:
        keys.check_name(self.router, "router")
        keys.check_name(self.swarm, "swarm")


@dataclass(frozen=True)
class RouterStatus:
    """What a router answers on its status key (JSON; ids are Zenoh ids in hex)."""

    id: str
    swarm: str
    zid: str
    pid: int
    uptime_s: float
    routers: tuple[str, ...] = ()
    peers: tuple[str, ...] = ()
    clients: tuple[str, ...] = ()
    robots_alive: tuple[str, ...] = ()
    world_alive: bool = False
    routers_alive: tuple[str, ...] = ()
    queries: int = 0
    role: str = "router"

    def to_bytes(self) -> bytes:
        """The JSON payload of this status."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> RouterStatus:
        """Parse a payload; ``ValueError`` if it is not a router status."""
        if len(data) > MAX_STATUS_BYTES:
            raise ValueError(f"router status of {len(data)} bytes")
        doc = json.loads(data)
        names = {f.name: f for f in dataclasses.fields(cls)}
        if not isinstance(doc, dict) or doc.get("role") != "router" or not set(doc) <= set(names):
            raise ValueError("not a router status")
        types = {"str": str, "int": int, "float": (int, float), "bool": bool}
        for name, value in doc.items():
            kind = names[name].type
            ok = (isinstance(value, list) and all(isinstance(x, str) for x in value)) if kind.startswith("tuple") \
                else isinstance(value, types[kind]) and (kind != "int" or not isinstance(value, bool))
            if not ok:
                raise ValueError(f"router status field {name} is {type(value).__name__}")
        try:
            out = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()})
        except TypeError as exc:  # a missing field
            raise ValueError(str(exc)) from None
        keys.check_name(out.id, "router")
        return out


@dataclass
class _Members:
    """Swarm members seen through liveliness tokens (robots, world, routers)."""

    robots: set[str] = field(default_factory=set)
    routers: set[str] = field(default_factory=set)
    world: bool = False

    def update(self, swarm: str, key: str, present: bool) -> None:
        """Apply one liveliness sample; unknown keys are ignored."""
        if key == keys.world_alive(swarm):
            self.world = present
            return
        for parse, names in ((lambda k: keys.robot_from_key(k, "alive", swarm), self.robots),
                             (lambda k: rk.router_from_key(k, "alive", swarm), self.routers)):
            try:
                name = parse(key)
            except keys.BadName:
                continue
            (names.add if present else names.discard)(name)
            return


def transports(session: zenoh.Session) -> dict[str, LinkKind]:
    """Zenoh id -> kind of every unicast transport the session has."""
    out = {}
    for t in session.info.transports():
        kind = str(t.whatami).lower()
        if not t.is_multicast and kind in LinkKind._value2member_map_:
            out[str(t.zid)] = LinkKind(kind)
    return out


class RouterNode:
    """Token, status queryable and topology log of one router; ``stop`` ends ``run``."""

    def __init__(self, session: zenoh.Session, cfg: RouterConfig,
                 log: Callable[[str], None] | None = None) -> None:
        self.session, self.cfg = session, cfg
        self.log = log or (lambda text: print(f"cslam router {cfg.router}: {text}", file=sys.stderr, flush=True))
        self.stop = threading.Event()
        self.q: queue.Queue = queue.Queue()
        self.members = _Members()
        self.links: dict[str, LinkKind] = {}
        self.queries = 0
        self.t0 = time.monotonic()

    def status(self) -> RouterStatus:
        """This router's status now."""
        by = {k: tuple(sorted(z for z, v in self.links.items() if v is k)) for k in LinkKind}
        return RouterStatus(id=self.cfg.router, swarm=self.cfg.swarm, zid=str(self.session.info.zid()),
                            pid=os.getpid(), uptime_s=round(time.monotonic() - self.t0, 3),
                            routers=by[LinkKind.ROUTER], peers=by[LinkKind.PEER], clients=by[LinkKind.CLIENT],
                            robots_alive=tuple(sorted(self.members.robots)), world_alive=self.members.world,
                            routers_alive=tuple(sorted(self.members.routers)), queries=self.queries)

    def _declare(self, declared: contextlib.ExitStack) -> None:
        """The token, the status queryable and the liveliness subscribers, each undeclared by ``declared``."""
        sw, q, live = self.cfg.swarm, self.q, self.session.liveliness()
        on_alive = lambda s: q.put(("alive", str(s.key_expr), s.kind == zenoh.SampleKind.PUT))  # noqa: E731
        declared.callback(live.declare_token(rk.router_alive(sw, self.cfg.router)).undeclare)
        declared.callback(self.session.declare_queryable(rk.router_status(sw, self.cfg.router),
                                                         lambda x: q.put(("query", x))).undeclare)
        declared.callback(live.declare_subscriber(f"{keys.ROOT}/{sw}/alive/**", on_alive, history=True).undeclare)
        declared.callback(live.declare_subscriber(rk.router_alive_all(sw), on_alive, history=True).undeclare)

    def _refresh(self) -> None:
        """Read the transports; log each one that came or went."""
        now = transports(self.session)
        for zid in sorted(set(now) | set(self.links)):
            if now.get(zid) != self.links.get(zid):
                gone = zid not in now
                self.log(f"{'-' if gone else '+'} {(self.links if gone else now)[zid].value} {zid}")
        self.links = now

    def _handle(self, item: tuple) -> None:
        if item[0] == "alive":
            self.members.update(self.cfg.swarm, item[1], item[2])
            return
        self._refresh()
        with item[1] as query:  # leaving the block finalizes the query
            query.reply(rk.router_status(self.cfg.swarm, self.cfg.router), self.status().to_bytes())
            self.queries += 1

    def run(self) -> int:
        """Serve until ``stop`` is set; returns 0. The declarations live in one ``ExitStack``
        (undeclared in reverse order on the way out, also when declaring fails partway)."""
        with contextlib.ExitStack() as declared:
            self._declare(declared)
            self.log(f"routing swarm {self.cfg.swarm} as {self.session.info.zid()}")
            next_refresh = 0.0
            while not self.stop.is_set():
                if time.monotonic() >= next_refresh:
                    self._refresh()
                    next_refresh = time.monotonic() + TOPOLOGY_EVERY_S
                try:
                    self._handle(self.q.get(timeout=POLL_S))
                except queue.Empty:
                    pass
        self.log("stopped")
        return 0


def query_routers(session: zenoh.Session, swarm: str, timeout: float = 2.0) -> dict[str, RouterStatus]:
    """Every router's status that answers within ``timeout`` s (undecodable replies skipped)."""
    out = {}
    for reply in session.get(rk.router_status_all(swarm), consolidation=zenoh.ConsolidationMode.NONE,
                             timeout=timeout):
        if reply.ok is None:
            continue
        try:
            st = RouterStatus.from_bytes(reply.ok.payload.to_bytes())
        except (ValueError, keys.BadName):
            continue
        out[st.id] = st
    return out
