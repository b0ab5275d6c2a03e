"""Thread-safe state of a robot node: in-order frame delivery and the world's communication graphs."""
from __future__ import annotations

import threading
import time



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


class CommGraphs:
    """The world's communication graphs by step (meet-up-only communication, thread-safe).

    A peer's map of step k is accepted only if the graph of step k has the edge (me, peer); the
    world makes the graph with ``sim.world.in_range``, which ``swarm.run.delivery`` applies
    in-process. Graphs of the last ``keep`` steps are kept.
    """

    def __init__(self, me: str, keep: int = 4000) -> None:
        self.me, self.keep = me, keep
        self._edges: dict[int, frozenset[str]] = {}  # step -> peers in range of me
        self.newest = -1
        self._cond = threading.Condition()

    def put(self, step: int, edges) -> None:
        """Record the graph of ``step`` (edges: iterable of [a, b] pairs)."""
        near = frozenset(b if a == self.me else a for a, b in edges if self.me in (a, b))
        with self._cond:
            self._edges[step] = near
            self.newest = max(self.newest, step)
            if len(self._edges) > self.keep:
                for old in sorted(self._edges)[:len(self._edges) - self.keep]:
                    del self._edges[old]
            self._cond.notify_all()

    def in_range(self, step: int) -> frozenset[str] | None:
        """Peers in range of me at ``step`` (None: that step's graph is unknown)."""
        with self._cond:
            return self._edges.get(step)

    def wait(self, step: int, timeout: float, stop: threading.Event | None = None) -> frozenset[str] | None:
        """Block until the graph of ``step`` is known (None on timeout)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while step not in self._edges:
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()) or self.newest > step + self.keep:
                    return None
                self._cond.wait(min(left, 0.1))
            return self._edges[step]
