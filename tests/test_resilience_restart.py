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
import subprocess

import numpy as np
import pytest

from swarm.node.config import load_scenario
from swarm.runner import simulate
from test_resilience_support import CLI, poll, status_of, up_client

STEPS, SEED, KILL_AT = 800, 3, 400


def _kill_tree(proc: subprocess.Popen, pids: list[int]) -> None:
    for pid in [proc.pid, *pids]:
        for sig in (signal.SIGCONT, signal.SIGKILL):
            try:
                os.killpg(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
    proc.wait(timeout=10)


@pytest.mark.slow
def test_robot_killed_and_resumed_ends_with_the_same_local_map(tmp_path):
    out = tmp_path / "up"
    proc = subprocess.Popen(CLI + ["up", "--scenario", "paper-square", "--seed", str(SEED), "--steps", str(STEPS),
                                   "--pace", "lockstep", "--out", str(out), "--no-plots", "--no-progress",
                                   "--timeout", "120", "--respawn", "1", "--checkpoint-every", "100"],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    pids: list[int] = []
    try:
        run = poll(lambda: (out / "run.json").exists() and json.loads((out / "run.json").read_text()), 20, "run.json")
        pids = list(run["pids"].values())
        def r2_checkpoint():
            """r2's last written checkpoint once it is >= KILL_AT (its status step may run ahead)."""
            got = status_of(session, run, "r2")
            ck = got.extra.get("checkpoint_step") if got else None
            return ck if ck is not None and ck >= KILL_AT else None

        with up_client(run) as session:
            at = poll(r2_checkpoint, 60, f"r2's checkpoint of step {KILL_AT}", 0.01)
            os.killpg(run["pids"]["r2"], signal.SIGKILL)
        _, err = proc.communicate(timeout=150)
    finally:
        _kill_tree(proc, pids)
    assert proc.returncode == 0, err
    assert "r2 exited with code -9; restarting it from its checkpoint" in err
    log = (out / "logs" / "r2.log").read_text()
    m = re.search(r"resumed at step (\d+), caught up (\d+) steps in ([\d.]+) s", log)
    assert m, log[-2000:]
    resumed, caught, secs = int(m[1]), int(m[2]), float(m[3])
    print(f"\nr2 killed after its checkpoint of step {at}, resumed from checkpoint {resumed}, caught up {caught} steps in {secs:.3f} s")
    # the catch-up from the archive ends where live frames begin (the world may still be running)
    assert resumed % 100 == 0 and resumed >= at and 0 < caught <= STEPS - resumed
    res = simulate(load_scenario("paper-square", STEPS), SEED, ["mp", "tmp"])
    got = np.load(out / "maps.npz")
    for rid, lm in res.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], lm.ids)
        assert np.array_equal(got[f"local_{rid}_xy"], lm.xy)  # bit for bit
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == STEPS and metrics["curve"]["step"] == res.record_steps
    status = json.loads((out / "status.json").read_text())
    assert status["r2"]["extra"]["resumed_from"] == resumed and status["r2"]["step"] == STEPS
    assert "Traceback" not in log and "Traceback" not in (out / "logs" / "r1.log").read_text()


def test_checkpoint_round_trip_restores_filter_and_rng(tmp_path):
    """Unit: snapshot -> atomic write -> read -> restore gives the same filter, rng and records."""
    from swarm.node import checkpoint
    from swarm.node.config import RobotConfig
    from swarm.node.robot import RobotNode
    from sim.world import World

    sc = load_scenario("paper-square", 120)
    cfg = RobotConfig("r1", 0, sc, 5, "t", ("mp",), 40, 40, True, state_dir=str(tmp_path))
    a, b = RobotNode(None, cfg), RobotNode(None, cfg)
    world = World(sc, 5)
    frames = [world.advance()["r1"] for _ in range(120)]
    for f in frames[:60]:
        a.filter.step(f)
        a.recorder.pose(f.step, a.filter.pose_estimate())
    a.sequencer.next_step, a.map_seq = 61, 2
    checkpoint.write(checkpoint.path_for(tmp_path, "r1"), checkpoint.snapshot(a))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r1.ckpt"]  # no temp file left
    assert checkpoint.restore(b, checkpoint.read(checkpoint.path_for(tmp_path, "r1"), cfg)) == 60
    assert b.sequencer.next_step == 61 and b.map_seq == 2
    for f in frames[60:]:
        a.filter.step(f)
        b.filter.step(f)
    assert np.array_equal(a.filter.state.lm_mean, b.filter.state.lm_mean)
    assert np.array_equal(a.filter.state.pose, b.filter.state.pose)
    assert np.array_equal(a.recorder.traj, b.recorder.traj)
    other = RobotConfig("r1", 0, sc, 6, "t", ("mp",), 40, 40, True, state_dir=str(tmp_path))
    with pytest.raises(checkpoint.CheckpointError, match="another run"):
        checkpoint.read(checkpoint.path_for(tmp_path, "r1"), other)
