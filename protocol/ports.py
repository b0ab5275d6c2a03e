"""Free TCP ports for listeners, chosen outside the kernel's ephemeral port range.

``bind(("127.0.0.1", 0))`` hands out a port of the ephemeral range (Linux: 32768-60999),
the same range every outgoing connection takes its local port from. Between the moment a
port is picked and the moment the child process listens on it, any connection on the
machine may take it, and the child fails with "Address already in use" (seen once in a
full test run, with `cslam up` starting six processes that connect to each other). A port
below the ephemeral range is never given to a connection, so only another listener could
take it, and :func:`free_tcp_port` picks those at random.
"""
from __future__ import annotations

import random
import socket
from pathlib import Path

RANGE_FILE = "/proc/sys/net/ipv4/ip_local_port_range"
DEFAULT_RANGE = (32768, 60999)  # Linux's default ephemeral range
FLOOR = 10000  # lowest port we hand out (below: well-known and registered services)
TRIES = 200


def ephemeral_range(path: str = RANGE_FILE) -> tuple[int, int]:
    """The kernel's ephemeral port range (first, last); DEFAULT_RANGE if it cannot be read."""
    try:
        lo, hi = (int(x) for x in Path(path).read_text().split())
    except (OSError, ValueError):
        return DEFAULT_RANGE
    return (lo, hi) if 0 < lo <= hi <= 65535 else DEFAULT_RANGE


def candidate_span(first: int, last: int) -> tuple[int, int]:
    """The [start, stop) span of ports to pick from, given the ephemeral range first..last."""
    if first - FLOOR >= 1000:
        return FLOOR, first
    if 65535 - last >= 1000:
        return last + 1, 65536
    return 1024, 65536  # no room outside the range: anywhere unprivileged


def free_tcp_port(host: str = "127.0.0.1", rng: random.Random | None = None) -> int:
    """A TCP port free on ``host`` right now, outside the ephemeral range when possible.

    Tries up to TRIES random ports of :func:`candidate_span` (bind, release); if none is
    free, falls back to the kernel's choice (bind to port 0).
    """
    rng = rng or random.SystemRandom()
    start, stop = candidate_span(*ephemeral_range())
    for _ in range(TRIES):
        port = rng.randrange(start, stop)
        if _bindable(host, port):
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def _bindable(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


class DistinctPorts:
    """``free_tcp_port`` for the listeners of one launch, never the same port twice.

    Each draw is free when it is made and released at once, so two draws may give the same port:
    with the 34 listeners of a 32-robot ``cslam up`` over the 22,768 ports below the ephemeral
    range, 1 - exp(-34 * 33 / (2 * 22,768)) = 2.4% of launches (a robot failed with "Address
    already in use" in 1 of ~15 such runs of ``bench/scale.py``).
    """

    def __init__(self, host: str = "127.0.0.1", rng: random.Random | None = None) -> None:
        self.host, self.rng, self.taken = host, rng, set()

    def take(self) -> int:
        """A port free on ``host`` now that no earlier ``take`` returned (OSError after TRIES draws)."""
        for _ in range(TRIES):
            port = free_tcp_port(self.host, self.rng)
            if port not in self.taken:
                self.taken.add(port)
                return port
        raise OSError(f"no free TCP port on {self.host} left that this launch has not taken")
