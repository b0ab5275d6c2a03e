"""``cslam replay``'s core: a recording played back into a swarm at ``speed`` times its pace.

Entries are read in receive-time order (streamed from the file). A published sample is
put again, exact bytes, on its key (the swarm chunk renamed to ``swarm`` if given) through
a reliable, blocking publisher per key, at ``t0 + (log_time - first log_time) / speed``.
With ``serve`` the replay also stands in for the queryables it recorded answers of
(Status, GroundTruth, RobotResult, TruthLog): a query gets the latest recorded reply of each matching key
received up to the current replay position; and recorded liveliness tokens are declared
and undeclared as they were (so viewers see robots join and leave). Queries are answered
from this thread while it waits for the next entry (callbacks only enqueue).
"""
from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from swarm.node.mcap_record import Entry, Origin, read_entries, rename_swarm


@dataclass(frozen=True)
class ReplayConfig:
    """swarm : rename to this swarm (None: as recorded); speed : pace factor (inf: no waiting);
    serve : answer queries with recorded replies and replay liveliness; linger_s : keep serving
    that long after the last entry [s]."""

    swarm: str | None = None
    speed: float = 1.0
    serve: bool = True
    linger_s: float = 0.0


@dataclass
class ReplaySummary:
    """Samples put, their bytes, replies answered and the wall time [s]."""

    messages: int = 0
    payload_bytes: int = 0
    answered: int = 0
    wall_s: float = 0.0


class Replayer:
    """Plays ``path`` into ``session`` (see the module docstring); ``run`` returns the summary."""

    def __init__(self, session, path: str | Path, cfg: ReplayConfig, stop: threading.Event) -> None:
        self.session, self.path, self.cfg, self.stop = session, Path(path), cfg, stop
        self.pubs: dict[str, object] = {}
        self.tokens: dict[str, object] = {}
        self.served: dict[str, bytes] = {}
        self.queries: queue.Queue = queue.Queue()
        self.summary = ReplaySummary()

    def _key(self, topic: str) -> str:
        return rename_swarm(topic, self.cfg.swarm) if self.cfg.swarm else topic

    def _declare_queryables(self, swarm: str, declared: contextlib.ExitStack) -> None:
        for part in ("status/**", "result/*", "truthlog", "truth"):
            declared.callback(self.session.declare_queryable(f"cslam/{swarm}/{part}", self.queries.put).undeclare)

    def _undeclare_played(self) -> None:
        """The liveliness tokens still up, then the publishers (``_play`` declares them as it goes)."""
        for d in [*self.tokens.values(), *self.pubs.values()]:
            d.undeclare()

    def run(self) -> ReplaySummary:
        """Replay every entry, then linger; stops early when ``stop`` is set.

        Declarations live in one ``ExitStack``: on the way out the tokens and publishers go,
        then the queryables (declared at the first entry, with ``serve``)."""
        t_start = time.monotonic()
        first_ns = t0 = None
        with contextlib.ExitStack() as declared:
            for e in read_entries(self.path):
                if self.stop.is_set():
                    break
                if first_ns is None:
                    first_ns, t0 = e.log_ns, time.monotonic()
                    if self.cfg.serve:
                        self._declare_queryables(self.cfg.swarm or e.topic.split("/")[1], declared)
                    declared.callback(self._undeclare_played)
                self._wait_until(t0 + (e.log_ns - first_ns) / 1e9 / self.cfg.speed)
                self._play(e)
            if self.cfg.serve:
                self._wait_until(time.monotonic() + self.cfg.linger_s)
        self.summary.wall_s = time.monotonic() - t_start
        return self.summary

    def _play(self, e: Entry) -> None:
        key = self._key(e.topic)
        if e.origin is Origin.SAMPLE:
            pub = self.pubs.get(key)
            if pub is None:
                pub = self.pubs[key] = self.session.declare_publisher(
                    key, reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK)
            pub.put(e.payload)
            self.summary.messages += 1
            self.summary.payload_bytes += len(e.payload)
        elif not self.cfg.serve:
            return
        elif e.origin is Origin.REPLY:
            self.served[key] = e.payload
        elif json.loads(e.payload).get("event") == "put":
            if key not in self.tokens:
                self.tokens[key] = self.session.liveliness().declare_token(key)
        elif key in self.tokens:
            self.tokens.pop(key).undeclare()

    def _wait_until(self, t: float) -> None:
        """Answer queries until monotonic time ``t`` (or ``stop``)."""
        while not self.stop.is_set():
            left = t - time.monotonic()
            if left <= 0 and self.queries.empty():
                return
            try:
                query = self.queries.get(timeout=max(0.0, min(left, 0.1)))
            except queue.Empty:
                continue
            self._answer(query)

    def _answer(self, query) -> None:
        with query:
            want = zenoh.KeyExpr(str(query.key_expr))
            for key, payload in list(self.served.items()):
                if want.intersects(zenoh.KeyExpr(key)):
                    query.reply(key, payload)
                    self.summary.answered += 1
