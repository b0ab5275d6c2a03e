"""Rejoin: a robot drops its Zenoh session and opens a new one, keeping all it has learned.

Why: a robot can end up connected to the world but cut off from its routes: frames stop
arriving on its subscriber and the world's archive no longer answers (a race in Zenoh's
clean-up of a dead link when the same peer is reached again by another address; see
docs/zenoh-notes.md). Nothing inside the old session mends that, but a new session has a
new Zenoh id, so every link and route to it is built afresh.

How: ``RejoinPolicy.request(reason)`` stops the node's threads; once they have stopped
the node snapshots its state in memory exactly as a checkpoint
(``swarm.node.checkpoint.snapshot``: particles, rng, records, seqs). ``cslam robot``
(:func:`run_rejoining`) then opens a new session and builds a new node restored from that
snapshot, which fetches the frames after it from the world's archive, as ``--resume``
does; the local map stays the uninterrupted run's bit for bit.

When: on SIGUSR1; when the :class:`StallWatch` fires (frames after a gap are buffered,
the world is ahead, yet no frame was applied for ``stall_s`` seconds); and when the world
has been lost for ``stall_s`` but a liveliness query still finds its token (our
subscriber missed its return), asked once every ``stall_s`` while it is lost.
"""
from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass
from typing import Callable


class StallWatch:
    """Says when a robot is stuck behind a gap the archive does not fill.

    ``progress()`` (filter thread) marks a frame applied; ``stalled(gap_pending)`` (main
    thread) is True once ``stall_s`` [s] passed without progress while a gap is pending.
    ``stall_s`` 0 turns the watch off. ``clock`` gives ``now`` [s].
    """

    def __init__(self, stall_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.stall_s, self.clock = stall_s, clock
        self.last_progress = clock()

    def progress(self) -> None:
        """A frame was applied now (filter thread)."""
        self.last_progress = self.clock()

    def idle_s(self) -> float:
        """Seconds since the last frame was applied (or since the watch started)."""
        return self.clock() - self.last_progress

    def stalled(self, gap_pending: bool) -> bool:
        """True once ``stall_s`` [s] passed without a frame applied while ``gap_pending``."""
        return self.stall_s > 0 and gap_pending and self.idle_s() > self.stall_s


@dataclass
class WorldWatch:
    """The world's liveliness as this robot sees it: ``seen`` once, ``alive`` now, ``lost_at`` [s];
    ``last_lost_wall`` [s since the epoch]: when its token last went, kept after it came back (so a
    launcher that could not reach us meanwhile still learns when we saw the world go)."""

    seen: bool = False
    alive: bool = False
    lost_at: float | None = None
    last_lost_wall: float | None = None

    def update(self, alive: bool, now: float, done: bool, step: int, wall: float | None = None) -> str | None:
        """The token came or went at ``now`` (monotonic [s]; ``wall``: the same instant since the
        epoch); returns the line to log, if any."""
        if not alive and self.alive and wall is not None:
            self.last_lost_wall = wall
        line = None
        if alive and self.seen and self.lost_at is not None:
            line = f"world is back (was gone {now - self.lost_at:.1f} s)"
        elif not alive and not done:
            line = f"world lost at step {step}; keeping the maps, waiting for it"
        self.alive, self.seen = alive, self.seen or alive
        self.lost_at = None if alive else now
        return line

    def lost_for(self, now: float) -> float:
        """Seconds the world has been lost (0 while alive or never seen)."""
        return now - self.lost_at if self.seen and not self.alive and self.lost_at is not None else 0.0


class RejoinPolicy:
    """When to drop the session and rejoin (see the module docstring). ``probe()`` asks liveliness
    for the world's token; ``stop`` is set by ``request``."""

    def __init__(self, stall: StallWatch, world: WorldWatch, probe: Callable[[], None],
                 stop: threading.Event) -> None:
        self.stall, self.world, self.probe, self.stop = stall, world, probe, stop
        self.reason: str | None = None
        self._probed_at = float("-inf")

    def check(self, now: float, gap_pending: bool, done: bool, step: int) -> None:
        """Rejoin once the stall watch fires; probe a long-lost world (main thread, ``now`` [s])."""
        if self.reason is not None:
            return
        if self.stall.stalled(gap_pending):
            self.request(f"stalled: no frame applied for {self.stall.idle_s():.0f} s at step {step}, a gap pending")
        elif self._probe_due(now, done):
            self._probed_at = now
            self.probe()

    def _probe_due(self, now: float, done: bool) -> bool:
        s = self.stall.stall_s
        return s > 0 and not done and self.world.lost_for(now) > s and now - self._probed_at > s

    def probe_reply(self, found: bool) -> None:
        """A reply to the probe: a world token found while ours says lost means broken routes."""
        if found and not self.world.alive and self.reason is None:
            self.request("the world's token answers a query but its subscriber lost it")

    def request(self, reason: str) -> None:
        """Stop this node so that a new one on a new session goes on from its state (any thread)."""
        self.reason = reason
        self.stop.set()


def run_rejoining(open_session: Callable, make_node: Callable, on_signals: Callable, log: Callable,
                  terminated: Callable[[], bool] = lambda: False) -> int:
    """Run robot nodes one after another, each on a new session, until one ends without a rejoin.

    ``open_session()`` is a context manager giving a session; ``make_node(session, state)``
    builds a node (``state``: None, or the snapshot the last node left); ``on_signals(node)``
    installs the stop handlers; ``terminated()`` True means one fired (no further node).
    SIGUSR1 asks the running node to rejoin. Returns the exit code of the last node.
    """
    state = None
    while True:
        with open_session() as session:
            node = make_node(session, state)
            on_signals(node)
            if hasattr(signal, "SIGUSR1"):
                signal.signal(signal.SIGUSR1, lambda *_: node.rejoin.request("SIGUSR1"))
            code = node.run()
        if node.rejoin_state is None or terminated():
            return code
        state = node.rejoin_state
        log(f"rejoining with a new Zenoh session at step {node.core.recorder.step} "
            f"({node.rejoin.reason}; rejoin {state['process']['rejoins']})")
