"""The world process' queryables (a mixin of ``swarm.node.world.WorldNode``), served fairly.

Answers, from the world's state: the frame archive (``frames`` of a robot for a step
span, as ``keys.parse_archive_parameters`` reads it), the ground truth of the current
step, the truth log (trajectories so far), and the world's Status.

Fairness (issue 18): two service threads with bounded queues. The *status* thread
answers status and truth queries only, so a status answer never waits behind the
archive. The *archive* thread answers archive and truth-log queries:

- one archive query gets at most ``ArchiveShare.max_reply`` frames; if it asked for more
  (or the rate limit cut it), the frames sent are followed by an error reply
  ``partial: sent steps a..b of lo..hi; ask again from_step=b+1`` (a robot ignores error
  replies and asks again from the step it got to, ``swarm.node.frames.FilterLoop.fetch``);
- each query costs 1 + the frames sent, from a token bucket of its querier (its Zenoh id
  when the query carries source info, else the archive's robot) and from one bucket
  shared by all queriers; with no token left the query gets only the error reply
  ``busy: ...``.

A query that finds its queue full is dropped in the callback (Zenoh then closes it with
no reply) and counted. The counts are in the world Status' ``extra``; a bad query is
logged through the world's rate-limited ``RejectLog`` (``swarm.node.log``).
"""
from __future__ import annotations

import os
import queue
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from protocol import keys
from protocol.codec import encode
from protocol.errors import ProtocolError
from protocol.messages import GroundTruth, Status
from protocol.results import TruthLog, truth_log
from swarm.node.events import WorldQuery, WorldQueryIn


@dataclass(frozen=True)
class ArchiveShare:
    """Archive limits: frames per reply set, token buckets [frames/s, frames], queue sizes.

    max_reply matches the robots' ``FETCH_CHUNK`` (``swarm.node.frames``) so their own
    queries are never cut. A frame is ~220 bytes on the wire.
    """

    max_reply: int = 2000
    rate: float = 5000.0  # per querier
    burst: float = 10000.0
    total_rate: float = 10000.0  # all queriers together
    total_burst: float = 20000.0
    max_queriers: int = 1024
    archive_queue: int = 256
    status_queue: int = 64


class TokenBucket:
    """``burst`` tokens at most, refilled at ``rate`` per second (``now`` injected)."""

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.tokens, self.at = rate, burst, burst, now

    def refill(self, now: float) -> float:
        """Tokens available at ``now``."""
        self.tokens = min(self.burst, self.tokens + self.rate * max(0.0, now - self.at))
        self.at = max(self.at, now)
        return self.tokens


class FairShare:
    """Per-querier and total token buckets of the archive (pure: pass ``now``)."""

    def __init__(self, share: ArchiveShare, now: float = 0.0) -> None:
        self.share = share
        self.total = TokenBucket(share.total_rate, share.total_burst, now)
        self._buckets: OrderedDict[str, TokenBucket] = OrderedDict()

    def grant(self, who: str, want: int, now: float) -> int | None:
        """Frames (0..want) a query of ``who`` may have at ``now``, charged; None: refused (no token)."""
        mine = self._bucket(who, now)
        avail = min(mine.refill(now), self.total.refill(now))
        if avail < 1:
            return None
        n = max(0, min(want, int(avail) - 1))
        for b in (mine, self.total):
            b.tokens -= 1 + n
        return n

    def _bucket(self, who: str, now: float) -> TokenBucket:
        """``who``'s bucket (most recently used last); the least recently used go past max_queriers."""
        b = self._buckets.pop(who, None) or TokenBucket(self.share.rate, self.share.burst, now)
        self._buckets[who] = b
        while len(self._buckets) > self.share.max_queriers:
            self._buckets.popitem(last=False)
        return b


def querier_of(query, robot: str) -> str:
    """Who asks: the Zenoh id of the query's source info if it carries one, else the archive's robot."""
    info = getattr(query, "source_info", None)
    if info is not None:
        return f"zid:{info.source_id.zid}"
    return f"robot:{robot}"


class QueryStats:
    """Counts of the queryables (thread-safe): answered, frames sent, partial, refused; bad, dropped, failed."""

    FIELDS = ("archive_queries", "archive_frames", "archive_partial", "archive_refused", "queries_bad",
              "queries_dropped", "queries_failed")

    def __init__(self) -> None:
        self._counts = dict.fromkeys(self.FIELDS, 0)
        self._lock = threading.Lock()

    def count(self, name: str, n: int = 1) -> int:
        """Add ``n`` to ``name`` (one of FIELDS); returns the new count."""
        with self._lock:
            self._counts[name] += n
            return self._counts[name]

    def snapshot(self) -> dict[str, int]:
        """The counts."""
        with self._lock:
            return dict(self._counts)


class WorldQueries:
    """Query answering of the world node (it uses the node's world, archive, config and logs)."""

    share: ArchiveShare = ArchiveShare()

    def _init_queries(self) -> None:
        """The queues, limits and counters of the queryables (call from the node's __init__)."""
        self.archive_q: queue.Queue = queue.Queue(self.share.archive_queue)
        self.status_q: queue.Queue = queue.Queue(self.share.status_queue)
        self.fair = FairShare(self.share, time.monotonic())
        self.query_stats = QueryStats()

    def _offer(self, q_in: WorldQueryIn) -> None:
        """Zenoh callback: queue the query for its thread, never blocking (full: dropped, counted)."""
        q = self.status_q if q_in.kind.on_status_thread else self.archive_q
        try:
            q.put_nowait(q_in)
        except queue.Full:
            self.query_stats.count("queries_dropped")

    def _start_service(self) -> list[threading.Thread]:
        """Start the status and archive service threads (they stop with ``stop``)."""
        threads = [threading.Thread(target=self._serve, args=(q,), name=f"world-{name}", daemon=True)
                   for name, q in (("status", self.status_q), ("archive", self.archive_q))]
        for t in threads:
            t.start()
        return threads

    def _serve(self, q: queue.Queue) -> None:
        """A service thread: answer the queries of ``q`` until ``stop``."""
        while not self.stop.is_set():
            try:
                q_in: WorldQueryIn = q.get(timeout=0.1)
            except queue.Empty:
                continue
            self._serve_one(q_in.kind, q_in.robot, q_in.query)
            del q_in  # our last reference to the query, dropped before waiting for the next one

    def _serve_one(self, kind: WorldQuery, robot: str | None, query) -> None:
        """Answer one query; a bad one is counted and logged, a failed reply counted (never raised)."""
        with query:
            try:
                if kind is WorldQuery.ARCHIVE:
                    self._answer_archive(robot, query, time.monotonic())
                else:
                    for key, payload in self._answer(kind):
                        query.reply(key, payload)
            except ProtocolError as exc:
                self.query_stats.count("queries_bad")
                self.reject_log.rejected(str(query.selector), exc, kind=f"{kind.value}_query",
                                         what=f"bad {kind.value} query")
            except Exception as exc:  # a failed reply (querier gone): counted, never the thread
                if self.query_stats.count("queries_failed") == 1:
                    self._log(f"{kind.value} query failed: {exc!r} (further failures only counted)")

    def _answer_archive(self, robot: str, query, now: float) -> None:
        """Reply the archived frames asked for, bounded by ``max_reply`` and the token buckets."""
        lo, hi = keys.parse_archive_parameters(str(query.parameters))
        frames = self.archive[robot]
        first, last = max(lo, 1), min(hi, len(frames))
        want = max(0, last - first + 1)
        n = self.fair.grant(querier_of(query, robot), min(want, self.share.max_reply), now)
        if n is None:
            self.query_stats.count("archive_refused")
            query.reply_err(b"busy: archive rate limit, ask again later")
            return
        key = keys.frame_archive(self.cfg.swarm, robot)
        for payload in frames[first - 1:first - 1 + n]:
            query.reply(key, payload)
        self.query_stats.count("archive_queries")
        self.query_stats.count("archive_frames", n)
        if n < want:
            self.query_stats.count("archive_partial")
            query.reply_err(f"partial: sent steps {first}..{first + n - 1} of {lo}..{hi}; "
                            f"ask again from_step={first + n}".encode())

    def _answer(self, kind: WorldQuery) -> list[tuple[str, bytes]]:
        """(key, payload) replies of one truth, log or status query."""
        sw, k = self.cfg.swarm, self.world.step
        if kind is WorldQuery.TRUTH:
            msg = GroundTruth(step=k, landmarks=np.asarray(self.world.landmarks, np.float64),
                              robots=self.ids, poses=self.traj[:, k].copy())
            return [(keys.truth(sw), encode(msg))]
        if kind is WorldQuery.LOG:
            msg = TruthLog(step=k, done=self.done, robots=self.ids, traj=self.traj[:, :k + 1].copy(),
                           landmarks=np.asarray(self.world.landmarks, np.float64))
            return [(truth_log(sw), encode(msg))]
        return [(keys.world_status(sw), encode(self._status(k)))]

    def _status(self, k: int) -> Status:
        """The world's Status at step ``k`` (queryable counts in ``extra``)."""
        wall = time.monotonic() - self.t_start if self.t_start else 0.0
        roster = ",".join(self.ids)  # the run's robots, for status (a Status string holds 256 characters)
        return Status(role="world", id="world", pid=os.getpid(), step=k, peers_alive=sorted(self.alive),
                      rejected=dict(self.admission.rejected),
                      extra={"steps": self.cfg.scenario.steps, "robots": roster if len(roster) <= 256 else None,
                             "done": self.done, "wall_s": round(wall, 3),
                             "resumed_from": self.resumed_from,
                             "pace": str(self.cfg.pace) if self.cfg.pace.lockstep else self.cfg.pace.factor,
                             **self.query_stats.snapshot()})
