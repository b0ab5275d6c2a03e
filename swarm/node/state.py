"""Pure, thread-safe state of a robot node: in-order frame delivery and the peers' latest maps."""
from __future__ import annotations

import threading

from swarm.fusion.types import RobotMap

PEER_HISTORY = 8  # summaries kept per peer (fusion at step k may lag the newest one)


class FrameSequencer:
    """Hands out frames strictly in step order 1, 2, ...; buffers early ones, drops duplicates.

    ``next_step`` : the step the filter needs next. ``newest`` : the highest step seen.
    """

    def __init__(self, first_step: int = 1) -> None:
        self.next_step = first_step
        self.newest = first_step - 1
        self._buffer: dict[int, object] = {}

    def push(self, step: int, frame) -> bool:
        """Buffer ``frame`` of ``step``; False if it is a duplicate or already applied."""
        self.newest = max(self.newest, step)
        if step < self.next_step or step in self._buffer:
            return False
        self._buffer[step] = frame
        return True

    def pop_ready(self) -> list:
        """The frames that can be applied now, in order (consecutive from ``next_step``)."""
        out = []
        while self.next_step in self._buffer:
            out.append(self._buffer.pop(self.next_step))
            self.next_step += 1
        return out

    def gap(self) -> tuple[int, int] | None:
        """(first, last) missing steps before the earliest buffered frame, or None."""
        if not self._buffer:
            return None
        return self.next_step, min(self._buffer) - 1


class PeerMaps:
    """Latest map summaries of the live peers (latest seq wins), with a short per-step history."""

    def __init__(self, me: str) -> None:
        self.me = me
        self.alive: set[str] = set()
        self._maps: dict[str, dict[int, RobotMap]] = {}
        self._cond = threading.Condition()

    def set_alive(self, robot: str, alive: bool) -> None:
        """Liveliness change of ``robot`` (a gone peer's maps are dropped)."""
        with self._cond:
            if alive:
                self.alive.add(robot)
            else:
                self.alive.discard(robot)
                self._maps.pop(robot, None)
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
            self._cond.notify_all()

    def peers(self) -> list[str]:
        """Live peers (not me), sorted."""
        with self._cond:
            return sorted(self.alive - {self.me})

    def newest_step(self, robot: str) -> int | None:
        with self._cond:
            hist = self._maps.get(robot)
            return max(hist) if hist else None

    def at(self, step: int) -> dict[str, RobotMap]:
        """Each live peer's newest summary of a step <= ``step`` (peers without one are absent)."""
        with self._cond:
            out = {}
            for robot in sorted(self.alive - {self.me}):
                steps = [s for s in self._maps.get(robot, {}) if s <= step]
                if steps:
                    out[robot] = self._maps[robot][max(steps)]
            return out

    def wait_for(self, step: int, timeout: float, stop: threading.Event | None = None) -> bool:
        """Block until every live peer has a summary of ``step`` or later; False on timeout."""
        import time

        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                missing = [r for r in self.alive - {self.me}
                           if max(self._maps.get(r, {0: None}), default=0) < step]
                if not missing:
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._cond.wait(min(left, 0.1))
