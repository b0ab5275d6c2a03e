"""Turn off the SO_LINGER that Zenoh sets on its TCP links, so closing one never blocks.

Zenoh 1.x sets SO_LINGER to 10 s on every TCP link (a constant, no config key). When a
link's peer has become unreachable (a cut network, a peer behind a dead route), the
kernel still holds unsent bytes, and ``close()`` then blocks the Zenoh worker thread
that drops the link for the full 10 s. Two harms follow (both found with gdb on the
partition test, ``tests/test_partition.py``):

- the blocked worker serves no other link meanwhile (``protocol.zruntime`` reserves
  spare workers for that);
- the routing layer learns that the old link is gone only after the close returns. If
  the same peer is reachable by another address (the world listens on every
  interface, gossip tells robots all of them), a new transport to it opens within
  that window, and the late clean-up of the old one then removes routes the new one
  declared: the robot stays connected but its frames and archive replies no longer
  arrive, for good.

Without SO_LINGER ``close()`` returns at once and the kernel still sends what is left
in the background (the usual TCP behaviour). :class:`LingerSweeper` is a daemon thread
that looks at this process's TCP sockets (``/proc/self/fd``) and clears SO_LINGER on each
new one; links live far longer than the period. The period starts at ``period_s`` and doubles
after each sweep that met no new socket, up to ``max_period_s``, and falls back to ``period_s``
as soon as one appears: a sweep reads every descriptor, and in a 32-robot swarm a robot's
sweeps every 0.2 s took 6% of its CPU with nothing new to clear. It does not touch Zenoh's API
and never blocks; on a system without ``/proc`` it does nothing.
"""
from __future__ import annotations

import os
import socket
import struct
import threading

_LINGER_OFF = struct.pack("ii", 0, 0)
_started: "LingerSweeper | None" = None
_start_lock = threading.Lock()


def clear_linger(fd: int) -> bool | None:
    """Clear SO_LINGER on ``fd`` if it is a TCP socket that has it on.

    Returns True if cleared, False if it is a TCP socket without linger, None if ``fd``
    is no TCP socket (or closed meanwhile). Works on a duplicate of the descriptor: the
    socket is shared, so the option holds for Zenoh's descriptor too.
    """
    sock = _socket_of(fd)
    if sock is None:
        return None
    try:
        if sock.type != socket.SOCK_STREAM or sock.family not in (socket.AF_INET, socket.AF_INET6):
            return None
        on, _ = struct.unpack("ii", sock.getsockopt(socket.SOL_SOCKET, socket.SO_LINGER, 8))
        if not on:
            return False
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, _LINGER_OFF)
        return True
    except OSError:
        return None
    finally:
        sock.close()  # closes only the duplicate: Zenoh's descriptor keeps the socket open


def _socket_of(fd: int) -> socket.socket | None:
    """A socket object on a duplicate of ``fd``; None if ``fd`` is closed or no socket."""
    try:
        dup = os.dup(fd)
    except OSError:
        return None
    try:
        return socket.socket(fileno=dup)
    except OSError:
        os.close(dup)
        return None


class LingerSweeper:
    """A daemon thread clearing SO_LINGER on this process's new TCP sockets, every ``period_s`` to
    ``max_period_s`` [s] (``next_period``)."""

    def __init__(self, period_s: float = 0.2, fd_dir: str = "/proc/self/fd", max_period_s: float = 1.6) -> None:
        self.period_s, self.max_period_s, self.fd_dir = period_s, max_period_s, fd_dir
        self.cleared = 0  # sockets whose linger this sweeper turned off
        self.met_new = False  # the last sweep met a socket the one before had not seen, or cleared one
        self._seen: set[str] = set()  # the sockets of the last sweep
        self._done: set[str] = set()  # "socket:[inode]" cleared, or no TCP socket: not looked at again
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cslam-unlinger", daemon=True)

    def start(self) -> "LingerSweeper":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def sweep(self) -> int:
        """Look at every descriptor once; return how many sockets had their linger cleared."""
        try:
            names = os.listdir(self.fd_dir)
        except OSError:
            return 0
        live, cleared = set(), 0
        for name in names:
            try:
                target = os.readlink(os.path.join(self.fd_dir, name))
            except OSError:
                continue
            if not target.startswith("socket:"):
                continue
            live.add(target)
            if target in self._done:
                continue
            result = clear_linger(int(name))
            if result is not False:  # a TCP socket without linger yet is looked at again
                self._done.add(target)
            cleared += result is True
        self.met_new = bool(live - self._seen) or cleared > 0
        self._seen = live
        self._done &= live
        self.cleared += cleared
        return cleared

    def next_period(self, period: float) -> float:
        """The wait [s] before the next sweep: ``period_s`` after one that met a new socket, else doubled."""
        return self.period_s if self.met_new else min(2.0 * period, self.max_period_s)

    def _run(self) -> None:
        period = self.period_s
        while not self._stop.wait(period):
            self.sweep()
            period = self.next_period(period)


def start_sweeper(period_s: float = 0.2) -> LingerSweeper:
    """Start this process's one :class:`LingerSweeper` (idempotent); return it."""
    global _started
    with _start_lock:
        if _started is None:
            _started = LingerSweeper(period_s).start()
        return _started
