"""Peer loss with real processes: 3 robots at pace 5, one SIGKILLed or SIGSTOPped mid-run.

The survivors must see it gone via liveliness within 3 s of the signal (SIGKILL: ms;
SIGSTOP: the 2 s lease), list it in ``extra.lost`` (not in ``peers_alive``), keep its
``peer_map_age_s`` growing, stop fusing its map after ``--peer-ttl``, keep stepping, and
log no traceback.
"""
from __future__ import annotations

import signal
import time

import pytest

from test_resilience_support import Swarm, poll, trio

PEER_TTL = 1.0


def _gone(sw: Swarm, rid: str, victim: str):
    st = sw.status(rid, "r1")
    return st if st is not None and victim not in st.peers_alive and victim in st.extra["lost"].split(",") else None


def _peer_loss(tmp_path, sig: int) -> float:
    sc = trio(tmp_path / "trio.json", 100_000)
    sw = Swarm(tmp_path, ["--scenario", str(sc), "--seed", "4", "--pace", "5"], ["r1", "r2", "r3"],
               robot_args=["--peer-ttl", str(PEER_TTL), "--fusion", "mp"])
    try:
        sw.start_world()
        for r in ("r1", "r2", "r3"):
            sw.start_robot(r)
        for r in ("r1", "r2"):  # running, fusing all three maps
            poll(lambda r=r: (st := sw.status(r, "r1")) and st.step > 100 and st.extra["fused_with"] == "r1,r2,r3",
                 30, f"{r} fusing with everyone")
        t_sig = sw.signal("r3", sig)
        seen = {}
        for r in ("r1", "r2"):
            st = poll(lambda r=r: _gone(sw, r, "r3"), 10, f"{r} to see r3 gone")
            seen[r] = time.monotonic() - t_sig
        detect = max(seen.values())
        print(f"\n{signal.Signals(sig).name}: r3 seen gone after {seen['r1']:.3f} s (r1), {seen['r2']:.3f} s (r2)")
        assert detect < 3.0
        ages, steps = [], []
        for _ in range(2):  # the lost peer's map age keeps growing; the survivors keep stepping
            st = poll(lambda: _gone(sw, "r1", "r3"), 5, "r1 status")
            ages.append(st.peer_map_age_s["r3"])
            steps.append(st.step)
            poll(lambda: (s := sw.status("r1", "r1")) and s.step > steps[-1] + 50, 10, "r1 to advance")
        assert ages[1] > ages[0] and steps[1] > steps[0]
        for r in ("r1", "r2"):  # after the ttl its stale map is no longer fused
            poll(lambda r=r: (s := sw.status(r, "r1")) and s.extra["fused_with"] == "r1,r2", 10,
                 f"{r} to stop fusing r3")
        st2 = poll(lambda: sw.status("r2", "r1"), 5, "r2 status")
        assert st2.step > 200 and "r3" not in st2.peers_alive
        assert sw.procs["r1"].poll() is None and sw.procs["r2"].poll() is None
    finally:
        sw.close()
    for r in ("r1", "r2", "world"):
        assert "Traceback" not in sw.log(r), sw.log(r)[-3000:]
    return detect


@pytest.mark.slow
def test_sigkill_robot_is_seen_lost_fast(tmp_path):
    assert _peer_loss(tmp_path, signal.SIGKILL) < 1.0  # a closed socket is seen at once


@pytest.mark.slow
def test_sigstop_robot_is_seen_lost_after_the_lease(tmp_path):
    assert 1.0 < _peer_loss(tmp_path, signal.SIGSTOP) < 3.0  # the 2 s lease
