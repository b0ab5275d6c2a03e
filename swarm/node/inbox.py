"""The robot node's peer inbox: peers' maps, their liveliness and the world's comm graphs -> the core.

One job: deciding what of the peers reaches the core. Runs on the main thread (Zenoh
callbacks only enqueue). Membership comes from evidence: only the scenario's robots
are peers; a liveliness token alone makes a peer *unverified* until its first valid
summary; a peer that withdrew its token having never sent one is forgotten, not lost. A map
in another frame than ours (``MapSummary.frame``: a robot run with the other start mode) is
ignored (``frame_mismatch``).
With a comm range, a peer's map of step k is kept only if the world's CommGraph of
step k links us (else counted as ``out_of_range``), as the in-process delivery decides.
"""
from __future__ import annotations

import time

from protocol import keys
from protocol.delta import MapDecoder
from protocol.errors import DUPLICATE, ProtocolError
from protocol.guard import Admission
from protocol.mapupdate import MapUpdate
from protocol.messages import CommGraph, MapSummary, map_frame
from swarm.core.fusion.types import Condensed, RobotMap, Track
from swarm.core.robot import RobotCore
from swarm.node.config import RobotConfig
from swarm.node.events import GraphIn, PeerMapIn, PeerToken
from swarm.node.state import CommGraphs
from swarm.node.status import Counters

MAX_PENDING = 256  # peer maps waiting for their step's CommGraph


class PeerInbox:
    """Admits peers' summaries into the core; tracks who is a verified peer."""

    def __init__(self, cfg: RobotConfig, core: RobotCore, counters: Counters) -> None:
        self.cfg, self.core, self.counters = cfg, core, counters
        self.admission = Admission(cfg.swarm)
        self.maps = MapDecoder()  # the peers' full MapUpdates: the bases of their deltas
        self.graphs = CommGraphs(cfg.robot) if cfg.scenario.comm_range is not None else None
        self.members = frozenset(cfg.scenario.robot_ids()) - {cfg.robot}
        self.frame = map_frame(cfg.core.known_starts)  # the frame our peers' maps must have
        self.verified: set[str] = set()  # peers that sent at least one valid summary
        self._pending: list[MapSummary] = []
        self._gone: set[str] = set()
        self.duplicates = 0  # second copies of a peer's last map (pulled and pushed)

    def unverified(self) -> list[str]:
        """Live peers (token present) not yet heard from, sorted."""
        return sorted(set(self.core.peers.peers()) - self.verified)

    def take_map(self, event: PeerMapIn) -> None:
        """Admit a peer's MapSummary or MapUpdate and keep its map (through the comm graph, if any).

        A delta whose base full update we do not hold is counted ``no_base`` and dropped (the
        peer's next full one brings it back); a second copy of the last map (``duplicate``) is
        counted in ``duplicates`` (not a rejection: a pull and a push of one map), no log line."""
        key, payload = event.key, event.payload
        self.counters.inbound(len(payload))
        try:
            m = self.admission.admit(key, payload, (MapSummary, MapUpdate), time.monotonic())
            if isinstance(m, MapUpdate) and m.robot in self.members:
                self.verified.add(m.robot)
                m = self.maps.take(m)
        except ProtocolError as exc:
            if exc.reason == DUPLICATE:  # a map we hold, pulled and pushed (swarm.node.fusion): no log line
                self.duplicates += 1
            else:
                self.counters.reject(key, exc)
            return
        if m is None:
            self.counters.ignore("no_base")
            return
        if m.robot not in self.members:
            self.counters.ignore("not_a_member")
            return
        if m.frame != self.frame:  # a robot of the other mode (known / unknown starts): not fusable
            self.counters.ignore("frame_mismatch")
            return
        self.verified.add(m.robot)
        if self.graphs is None:
            self._keep(m)
        else:
            self._pending.append(m)
            self._resolve_pending()

    def _keep(self, m: MapSummary) -> None:
        self.core.on_peer_map(m.robot, m.step, robot_map(m))

    def take_graph(self, event: GraphIn) -> None:
        """Admit the world's CommGraph of a step, then decide the peer maps waiting for it."""
        if self.graphs is None:
            return
        try:
            g = self.admission.admit(event.key, event.payload, CommGraph)
        except ProtocolError as exc:
            self.counters.reject(event.key, exc)
            return
        self.graphs.put(g.step, g.edges)
        self._resolve_pending()

    def _resolve_pending(self) -> None:
        """Keep each waiting map whose step's graph links us to its robot; ignore the out-of-range ones."""
        left = []
        for m in self._pending:
            near = self.graphs.in_range(m.step)
            if near is None:
                left.append(m)
            elif m.robot in near:
                self._keep(m)
            else:
                self.counters.ignore("out_of_range")
        for _ in left[:max(0, len(left) - MAX_PENDING)]:
            self.counters.ignore("out_of_range")
        self._pending = left[-MAX_PENDING:]

    def token(self, event: PeerToken) -> None:
        """A robot's liveliness token came or went."""
        try:
            robot = keys.robot_from_key(event.key, "alive", self.cfg.swarm)
        except keys.BadName:
            return
        if robot not in self.members:
            return  # a token alone makes no peer: not a robot of this run
        if event.alive and robot in self._gone:
            self._gone.discard(robot)
            self.admission.reset(robot)  # a restarted peer starts its seq over
        elif not event.alive:
            self._gone.add(robot)
        self.core.on_peer_alive(robot, event.alive)
        if not event.alive and robot not in self.verified:
            self.core.peers.forget(robot)  # withdrew before it ever sent a map: forgotten, not lost


def robot_map(m: MapSummary) -> RobotMap:
    """The core's ``RobotMap`` of a peer's summary, with its ddf marginal (``Condensed``) and its
    track (``Track``) when it carries them."""
    marginal = None if m.marginal_ids is None else Condensed(m.marginal_ids, m.marginal_mean, m.marginal_info)
    track = None if m.track_t is None else Track(m.track_t, m.track_xy, m.track_cov)
    return RobotMap(m.robot, m.weights, m.ids, m.positions, m.covariances, m.first_seen, marginal, track)
