"""The peers' latest map summaries one robot holds (thread-safe; the clock is injected)."""
from __future__ import annotations

import threading
import time
from typing import NamedTuple

from swarm.core.fusion.types import RobotMap

PEER_TTL_S = 10.0  # default: a lost peer's last map is still fused this long after it was received [s]


class Stamped(NamedTuple):
    """A peer's summary and the step it is of."""

    step: int
    map: RobotMap


PEER_HISTORY = 8  # summaries kept per peer (fusion at step k may lag the newest one)


class PeerMaps:
    """Latest map summaries of the peers (latest seq wins), with a short per-step history.

    Peer-loss policy: a peer whose liveliness token is gone is *lost*; its maps are kept
    (and still fused) until ``ttl_s`` [s] after the last one was received, then dropped
    from fusion. ``ttl_s`` 0 drops a lost peer's maps at once. ``clock`` gives ``now`` [s].
    """

    def __init__(self, me: str, ttl_s: float = 0.0, clock=None) -> None:
        self.me, self.ttl_s = me, float(ttl_s)
        self.clock = clock if clock is not None else time.monotonic
        self.alive: set[str] = set()
        self.lost: set[str] = set()
        self._maps: dict[str, dict[int, RobotMap]] = {}
        self._received: dict[str, float] = {}  # robot -> clock() of its last stored map
        self._cond = threading.Condition()

    def set_alive(self, robot: str, alive: bool) -> None:
        """Liveliness change of ``robot`` (a gone peer becomes lost; see the class docstring)."""
        with self._cond:
            if alive:
                self.alive.add(robot)
                self.lost.discard(robot)
            elif robot in self.alive:
                self.alive.discard(robot)
                if robot != self.me:
                    self.lost.add(robot)
            self._cond.notify_all()

    def forget(self, robot: str) -> None:
        """Drop every trace of ``robot`` (a token that went before any map came)."""
        with self._cond:
            self.alive.discard(robot)
            self.lost.discard(robot)
            self._maps.pop(robot, None)
            self._received.pop(robot, None)
            self._cond.notify_all()

    def put(self, robot: str, step: int, m: RobotMap) -> None:
        """Store peer ``robot``'s summary of ``step`` (the caller has checked its seq)."""
        if robot == self.me:
            return
        with self._cond:
            hist = self._maps.setdefault(robot, {})
            hist[step] = m
            for old in sorted(hist)[:-PEER_HISTORY]:
                del hist[old]
            self._received[robot] = self.clock()
            self._cond.notify_all()

    def peers(self) -> list[str]:
        """Live peers (not me), sorted."""
        with self._cond:
            return sorted(self.alive - {self.me})

    def lost_peers(self) -> list[str]:
        """Peers seen alive once whose liveliness token is gone now, sorted."""
        with self._cond:
            return sorted(self.lost)

    def newest_step(self, robot: str) -> int | None:
        with self._cond:
            hist = self._maps.get(robot)
            return max(hist) if hist else None

    def _usable(self) -> list[str]:
        """Peers whose maps may be fused now: live ones, and lost ones within ``ttl_s``."""
        now = self.clock()
        stale_ok = {r for r in self.lost if now - self._received.get(r, -1e300) <= self.ttl_s}
        return sorted((self.alive | stale_ok) - {self.me})

    def at(self, step: int) -> dict[str, Stamped]:
        """Each usable peer's newest summary of a step <= ``step`` (peers without one are absent)."""
        with self._cond:
            out = {}
            for robot in self._usable():
                steps = [s for s in self._maps.get(robot, {}) if s <= step]
                if steps:
                    out[robot] = Stamped(max(steps), self._maps[robot][max(steps)])
            return out

    def wait_alive(self, robots: set[str], timeout: float, stop: threading.Event | None = None) -> set[str]:
        """Block until every robot of ``robots`` (but me) is alive, at most ``timeout`` [s] or until
        ``stop``; returns the ones still not alive (empty: all are)."""
        return set(self._wait_until(lambda: set(robots) - self.alive - {self.me}, timeout, stop))

    def wait_for(self, step: int, timeout: float, stop: threading.Event | None = None,
                 only: set[str] | None = None) -> bool:
        """Block until every live peer (in ``only``, if given) has a summary of ``step`` or later;
        False on timeout."""
        return not self._wait_until(lambda: [r for r in self.alive - {self.me} if (only is None or r in only)
                                             and max(self._maps.get(r, {0: None}), default=0) < step],
                                    timeout, stop)

    def _wait_until(self, missing, timeout: float, stop: threading.Event | None):
        """Wait on the condition until ``missing()`` (called under the lock) is empty, ``timeout`` [s]
        passes or ``stop`` is set; returns its last value."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                left = deadline - time.monotonic()
                if not (out := missing()) or left <= 0 or (stop is not None and stop.is_set()):
                    return out
                self._cond.wait(min(left, 0.1))
