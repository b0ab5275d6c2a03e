"""Rejoin (swarm/node/rejoin.py): a robot drops its Zenoh session and opens a new one, keeping
its state. In lockstep, r2 gets SIGUSR1 near step 300 under ``cslam up``; it rejoins on a new
session, fetches what it missed from the archive, and the final local maps equal an
uninterrupted run's bit for bit. Plus the stall watch that triggers a rejoin by itself.
"""
from __future__ import annotations

import json
import os
import re
import signal

import pytest

from protocol import keys
from protocol.errors import ProtocolError
from sim.builtins import load as load_scenario
from swarm.node.config import LOCKSTEP, REALTIME
from swarm.node.events import WorldProbeReply
from swarm.node.rejoin import StallWatch
from swarm.node.robot import scenario_robot
from swarm.run.simulate import simulate
from test_resilience_support import assert_local_maps_equal, poll, status_of, up_client, up_lockstep

STEPS, SEED, HUP_AT = 800, 3, 300


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_stall_watch_fires_only_behind_a_pending_gap():
    clock = _Clock()
    w = StallWatch(5.0, clock)
    clock.t += 6
    assert not w.stalled(False)  # no gap: waiting for the world is no stall (lockstep, world gone)
    assert w.stalled(True)
    w.progress()
    clock.t += 4.9
    assert not w.stalled(True) and w.idle_s() == pytest.approx(4.9)
    clock.t += 0.2
    assert w.stalled(True)
    assert not StallWatch(0.0, clock).stalled(True)  # 0: off


def test_a_stalled_node_asks_to_rejoin_and_leaves_its_state():
    from swarm.node.robot import RobotNode

    cfg = scenario_robot(load_scenario("paper-square", 120), 0, 5, "t", ("mp",), LOCKSTEP, stall_s=2.0)
    node = RobotNode(None, cfg)
    clock = _Clock()
    node.rejoin.stall = StallWatch(2.0, clock)
    node.rejoin.check(clock.t, True, False, 0)
    assert node.rejoin.reason is None and not node.stop.is_set()
    clock.t += 3
    node.rejoin.check(clock.t, True, False, 0)
    assert node.rejoin.reason.startswith("stalled: no frame applied for 3 s") and node.stop.is_set()

    class _Done:
        def is_alive(self):
            return False

    node.counters.reject("cslam/t/map/r2", ProtocolError("malformed", "bad"))
    node.link.archive_queries, node.checkpoint_step = 7, None
    node.loop.thread = _Done()
    node._leave_rejoin_state()
    state = node.rejoin_state
    assert state["process"]["rejoins"] == 1 and state["next_step"] == node.loop.sequencer.next_step
    again = RobotNode(None, cfg, restore=state)  # the next node of the process
    assert again.rejoins == 1 and again.loop.catchup["resumed_from"] == 0
    assert again.counters.snapshot()["rejected"]["malformed"] == 1  # counts go on across sessions
    assert again.link.archive_queries == 7 and again.checkpoint_step is None  # no checkpoint file was written


def _lost_world_node(session, stall_s: float = 15.0):
    from swarm.node.robot import RobotNode

    cfg = scenario_robot(load_scenario("paper-square", 120), 0, 5, "tw", ("mp",), REALTIME, stall_s=stall_s)
    node = RobotNode(session, cfg)
    node.world.seen, node.world.alive, node.world.lost_at = True, False, 1000.0
    return node


def test_a_world_token_found_by_query_while_ours_is_lost_means_rejoin():
    """Unit, fake session: the probe is asked once per stall_s while the world is lost."""
    asked = []

    class _Reply:
        def __init__(self, ok):
            self.ok = ok

    class _Liveliness:
        def get(self, key, *, timeout, handler):
            asked.append(key)
            handler(_Reply(ok=None))  # an error reply (e.g. a timeout) proves nothing
            handler(_Reply(ok=object()))

    class _Session:
        def liveliness(self):
            return _Liveliness()

    node = _lost_world_node(_Session())
    node.rejoin.check(1010.0, False, False, 0)
    assert asked == []  # lost for 10 s < stall_s
    node.rejoin.check(1016.0, False, False, 0)
    node.rejoin.check(1020.0, False, False, 0)
    assert asked == ["cslam/tw/alive/world"]  # once per stall_s
    node._handle(node.control_q.get_nowait())
    assert node.rejoin.reason is None  # the error reply
    node._handle(node.control_q.get_nowait())
    assert node.rejoin.reason.startswith("the world's token answers") and node.stop.is_set()


def test_the_world_probe_over_zenoh(tmp_path):
    """Real sessions on loopback: a world token the node thinks lost is found by the probe."""
    from protocol.transport import ZenohOptions, free_tcp_port, loopback_endpoint, open_session

    ep = loopback_endpoint(free_tcp_port())
    with open_session(ZenohOptions(listen=(ep,), multicast_scouting=False)) as world, \
            open_session(ZenohOptions(connect=(ep,), multicast_scouting=False)) as robot:
        token = world.liveliness().declare_token(keys.world_alive("tw"))
        poll(lambda: list(robot.info.peers_zid()), 10, "the link to the world session")
        poll(lambda: any(r.ok is not None for r in robot.liveliness().get(keys.world_alive("tw"), timeout=1.0)),
             10, "the world's token known at the robot")  # the link can come up before the token crosses it
        node = _lost_world_node(robot, stall_s=1.0)
        node.rejoin.check(1002.0, False, False, 0)
        event = node.control_q.get(timeout=5)
        assert isinstance(event, WorldProbeReply) and event.found
        node._handle(event)
        assert node.rejoin.reason is not None
        token.undeclare()


@pytest.mark.slow
def test_sigusr1_rejoins_on_a_new_session_and_loses_nothing(tmp_path):
    out = tmp_path / "up"
    with up_lockstep(out, STEPS, SEED) as (proc, run):
        def r2_step():
            got = status_of(session, run, "r2")
            return got.step if got and got.step >= HUP_AT else None

        with up_client(run) as session:
            at = poll(r2_step, 60, f"r2 at step {HUP_AT}", 0.01)
            os.kill(run["pids"]["r2"], signal.SIGUSR1)
        _, err = proc.communicate(timeout=150)
    assert proc.returncode == 0, err
    log = (out / "logs" / "r2.log").read_text()
    m = re.search(r"rejoining with a new Zenoh session at step (\d+) \(SIGUSR1; rejoin 1\)", log)
    assert m, log[-2000:]
    left = int(m[1])
    m = re.search(r"resumed at step (\d+), caught up (\d+) steps in ([\d.]+) s", log)
    assert m and int(m[1]) == left, log[-2000:]
    print(f"\nr2 got SIGUSR1 at step >= {at}, left its session at step {left}, caught up {m[2]} steps in {m[3]} s")
    assert at <= left < STEPS
    res = simulate(load_scenario("paper-square", STEPS), SEED, ["mp", "tmp"])
    assert_local_maps_equal(out, res.final_local)  # bit for bit
    status = json.loads((out / "status.json").read_text())
    assert status["r2"]["extra"]["rejoins"] == 1 and status["r2"]["step"] == STEPS
    assert status["r1"]["extra"]["rejoins"] == 0
    assert "Traceback" not in log and "Traceback" not in (out / "logs" / "r1.log").read_text()
