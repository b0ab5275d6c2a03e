"""Restart without loss: in lockstep, r2 is SIGKILLed near step 400 and ``cslam up --respawn``
restarts it with ``--resume``; it restores its checkpoint (step 400), replays the frames it
missed from the world's archive and rejoins. The final local maps equal an uninterrupted
run's (``cslam simulate``, itself equal to ``up`` bit for bit) bit for bit.
"""
from __future__ import annotations

import json
import os
import re
import signal

import numpy as np
import pytest

from sim.builtins import load as load_scenario
from swarm.run.simulate import simulate
from test_resilience_support import assert_local_maps_equal, poll, status_of, up_client, up_lockstep

STEPS, SEED, KILL_AT = 800, 3, 400


@pytest.mark.slow
def test_robot_killed_and_resumed_ends_with_the_same_local_map(tmp_path):
    out = tmp_path / "up"
    with up_lockstep(out, STEPS, SEED, "--respawn", "1", "--checkpoint-every", "100") as (proc, run):
        def r2_checkpoint():
            """r2's last written checkpoint once it is >= KILL_AT (its status step may run ahead)."""
            got = status_of(session, run, "r2")
            ck = got.extra.get("checkpoint_step") if got else None
            return ck if ck is not None and ck >= KILL_AT else None

        with up_client(run) as session:
            at = poll(r2_checkpoint, 60, f"r2's checkpoint of step {KILL_AT}", 0.01)
            os.killpg(run["pids"]["r2"], signal.SIGKILL)
        _, err = proc.communicate(timeout=150)
    assert proc.returncode == 0, err
    assert "r2 exited with code -9; restarting it from its checkpoint" in err
    log = (out / "logs" / "r2.log").read_text()
    m = re.search(r"resumed at step (\d+), caught up (\d+) steps in ([\d.]+) s", log)
    assert m, log[-2000:]
    resumed, caught, secs = int(m[1]), int(m[2]), float(m[3])
    print(f"\nr2 killed after its checkpoint of step {at}, resumed from checkpoint {resumed}, "
          f"caught up {caught} steps in {secs:.3f} s")
    # the catch-up from the archive ends where live frames begin (the world may still be running)
    assert resumed % 100 == 0 and resumed >= at and 0 < caught <= STEPS - resumed
    res = simulate(load_scenario("paper-square", STEPS), SEED, ["mp", "tmp"])
    assert_local_maps_equal(out, res.final_local)  # bit for bit
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == STEPS and metrics["curve"]["step"] == res.record_steps
    status = json.loads((out / "status.json").read_text())
    assert status["r2"]["extra"]["resumed_from"] == resumed and status["r2"]["step"] == STEPS
    assert "Traceback" not in log and "Traceback" not in (out / "logs" / "r1.log").read_text()


def test_checkpoint_round_trip_restores_filter_and_rng(tmp_path):
    """Unit: snapshot -> atomic write -> read -> restore gives the same filter, rng and records."""
    from swarm.node import checkpoint
    from swarm.node.config import LOCKSTEP
    from swarm.node.robot import RobotNode, scenario_robot
    from sim.world import World

    sc = load_scenario("paper-square", 120)
    cfg = scenario_robot(sc, 0, 5, "t", ("mp",), LOCKSTEP, state_dir=str(tmp_path))
    a, b = RobotNode(None, cfg), RobotNode(None, cfg)
    world = World(sc, 5)
    frames = [world.advance()["r1"] for _ in range(120)]
    for f in frames[:60]:
        a.core.on_frame(f)
    a.loop.sequencer.next_step, a.link.map_seq = 61, 2
    checkpoint.write(checkpoint.path_for(tmp_path, "r1"), checkpoint.snapshot(a))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r1.ckpt"]  # no temp file left
    assert checkpoint.restore(b, checkpoint.read(checkpoint.path_for(tmp_path, "r1"), cfg)) == 60
    assert b.loop.sequencer.next_step == 61 and b.link.map_seq == 2 and b.core.frames == 60
    for f in frames[60:]:
        a.core.on_frame(f)
        b.core.on_frame(f)
    assert np.array_equal(a.core.filter.state.lm_mean, b.core.filter.state.lm_mean)
    assert np.array_equal(a.core.filter.state.pose, b.core.filter.state.pose)
    assert np.array_equal(a.core.recorder.traj, b.core.recorder.traj)
    assert a.core.recorder.record_steps == b.core.recorder.record_steps
    other = scenario_robot(sc, 0, 6, "t", ("mp",), LOCKSTEP, state_dir=str(tmp_path))
    with pytest.raises(checkpoint.CheckpointError, match="another run"):
        checkpoint.read(checkpoint.path_for(tmp_path, "r1"), other)
