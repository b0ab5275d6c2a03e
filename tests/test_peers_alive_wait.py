"""``PeerMaps.wait_alive``: a lockstep robot's wait, before its first frame, for every robot of the
run to be alive to it (``swarm.node.frames.FilterLoop._await_roster``)."""
from __future__ import annotations

import threading
import time

from swarm.core.peers import PeerMaps


def test_wait_alive_returns_once_every_robot_is_alive_and_names_the_missing_on_timeout():
    peers = PeerMaps("r1")
    peers.set_alive("r2", True)
    t0 = time.monotonic()
    assert peers.wait_alive({"r1", "r2", "r3"}, 0.3) == {"r3"}  # r3 never came: named, after the timeout
    assert time.monotonic() - t0 >= 0.3
    later = threading.Timer(0.2, peers.set_alive, ("r3", True))
    later.start()
    t0 = time.monotonic()
    assert peers.wait_alive({"r1", "r2", "r3"}, 10.0) == set()  # woken when r3 came, not at the timeout
    assert time.monotonic() - t0 < 5.0
    stop = threading.Event()
    stop.set()
    assert peers.wait_alive({"r4"}, 10.0, stop) == {"r4"}  # a stop ends the wait at once
