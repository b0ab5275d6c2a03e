"""World loss with real processes: the world is SIGKILLed mid-run (lockstep); the robots keep
running, answer status (``world_alive`` false) and result queries over Zenoh; a world
restarted with ``--resume`` (same scenario, seed and endpoint) re-simulates up to the robots'
step and the robots step on.
"""
from __future__ import annotations

import signal

import pytest

from protocol.results import RobotResult, result
from swarm.node.collect import query
from test_resilience_support import Swarm, poll


@pytest.mark.slow
def test_robots_survive_the_world_and_go_on_when_it_resumes(tmp_path):
    sw = Swarm(tmp_path, ["--scenario", "paper-square", "--seed", "2", "--pace", "lockstep", "--steps", "100000"],
               ["r1", "r2"], robot_args=["--fusion", "mp"])
    try:
        sw.start_world()
        for r in ("r1", "r2"):
            sw.start_robot(r)
        poll(lambda: (st := sw.status("r2", "r1")) and st.step > 200, 30, "robots stepping")
        sw.signal("world", signal.SIGKILL)
        sw.procs["world"].wait(timeout=5)
        down = {r: poll(lambda r=r: (st := sw.status(r, "r1")) and st.extra["world_alive"] is False and st, 10,
                        f"{r} to see the world gone") for r in ("r1", "r2")}
        frozen = max(st.step for st in down.values())
        again = poll(lambda: sw.status("r1", "r1"), 5, "r1 status while the world is down")
        assert again.step == down["r1"].step and again.landmarks_local > 0  # maps kept, no frames
        res = query(sw.session("r1"), result(sw.swarm, "r2"), RobotResult, timeout=2.0)
        assert res and res[0].step == down["r2"].step and not res[0].done
        assert all(p.poll() is None for n, p in sw.procs.items() if n != "world")
        sw.start_world(["--resume"])
        for r in ("r1", "r2"):
            poll(lambda r=r: (st := sw.status(r, "r1")) and st.extra["world_alive"] and st.step > frozen + 100,
                 30, f"{r} to step on after the world resumed")
        world = poll(lambda: sw.status("world", "r1"), 5, "world status")
        assert world.extra["resumed_from"] >= frozen
    finally:
        sw.close()
    for r in ("r1", "r2"):
        log = sw.log(r)
        assert "Traceback" not in log and "world lost at step" in log and "world is back" in log
    assert "resumed: re-simulated" in sw.log("world")
