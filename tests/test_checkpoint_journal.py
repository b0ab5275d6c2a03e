"""Checkpoints with a journal (``swarm.node.checkpoint.CheckpointWriter``): each save appends only the
rounds since the last one, and ``read`` rebuilds exactly what a whole snapshot holds."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from sim.builtins import load as load_scenario
from sim.world import World
from swarm.core.fusion.types import FusedMap
from swarm.node import checkpoint
from swarm.node.robot import RobotNode, scenario_robot
from swarm.node.config import LOCKSTEP

STEPS = 160


def fused(step: int) -> FusedMap:
    """A small fused map whose positions say its step."""
    ids = np.array([1, 2])
    return FusedMap(ids, np.full((2, 2), float(step)), ("r1", "r2"), np.full((2, 2), 0.5), np.zeros(2, np.int64))


@pytest.fixture()
def run(tmp_path):
    """A scenario robot with a state dir, its frames, and a fresh node factory for the same config."""
    sc = load_scenario("paper-square", STEPS)
    cfg = scenario_robot(sc, 0, 5, "t", ("mp",), LOCKSTEP, state_dir=str(tmp_path))
    world = World(sc, 5)
    return cfg, [world.advance()["r1"] for _ in range(STEPS)], lambda: RobotNode(None, cfg)


def feed(node, frames) -> None:
    """Apply frames and record one fused map per frame that ends a fusion round."""
    for f in frames:
        node.core.on_frame(f)
        if node.core.recorder.record_steps and node.core.recorder.record_steps[-1] == node.core.frames:
            node.core.recorder.fused_map(node.core.frames, "mp", fused(node.core.frames))


def saved_at_80(make, frames):
    """A node fed the first 80 frames and checkpointed once."""
    node = make()
    feed(node, frames[:80])
    node.checkpoints.save(node)
    return node


def reread(tmp_path, cfg) -> dict:
    """The recorder state that r1's checkpoint in ``tmp_path`` (and its journal) hold."""
    return checkpoint.read(checkpoint.path_for(tmp_path, "r1"), cfg)["core"]["recorder"]


def test_each_save_appends_only_the_new_rounds_and_read_rebuilds_the_whole_record(run, tmp_path):
    cfg, frames, make = run
    a = saved_at_80(make, frames)
    first = a.checkpoints.size
    feed(a, frames[80:])
    a.checkpoints.save(a)
    journal = a.checkpoints.journal
    with open(journal, "rb") as fh:
        chunks = [pickle.load(fh), pickle.load(fh)]
    steps = [[s for s, _, _ in c["local"]] for c in chunks]
    assert steps[0] and steps[1] and max(steps[0]) <= 80 < min(steps[1])  # the second save holds only new rounds
    assert a.checkpoints.size > first and journal.stat().st_size == a.checkpoints.size
    head = pickle.loads(checkpoint.path_for(tmp_path, "r1").read_bytes())["core"]["recorder"]
    assert head["local"] == [] and head["fused"] == {"mp": {}}
    got = reread(tmp_path, cfg)
    want = a.core.recorder.state_dict()
    assert got["record_steps"] == want["record_steps"] and len(got["local"]) == len(want["local"]) > 2
    for (gi, gx), (wi, wx) in zip(got["local"], want["local"]):
        assert np.array_equal(gi, wi) and np.array_equal(gx, wx)
    assert sorted(got["fused"]["mp"]) == sorted(want["fused"]["mp"])
    assert all(np.array_equal(got["fused"]["mp"][s].positions, f.positions) for s, f in want["fused"]["mp"].items())
    b = make()
    checkpoint.restore(b, checkpoint.read(checkpoint.path_for(tmp_path, "r1"), cfg))
    assert b.core.recorder.record().steps == a.core.recorder.record().steps
    assert np.array_equal(b.core.recorder.traj, a.core.recorder.traj)


def test_a_new_writer_starts_a_whole_journal_and_removes_the_old_one(run, tmp_path):
    cfg, frames, make = run
    a = saved_at_80(make, frames)
    old = a.checkpoints.journal
    b = make()
    checkpoint.restore(b, checkpoint.read(checkpoint.path_for(tmp_path, "r1"), cfg))
    feed(b, frames[80:])
    b.checkpoints.save(b)
    assert not old.exists() and b.checkpoints.journal.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r1.ckpt", b.checkpoints.journal.name]
    got = reread(tmp_path, cfg)
    assert got["record_steps"] == b.core.recorder.record_steps


def test_a_torn_tail_is_ignored_and_a_short_journal_is_refused(run, tmp_path):
    """A crash after the journal append but before the checkpoint leaves bytes the checkpoint does not name."""
    cfg, frames, make = run
    a = saved_at_80(make, frames)
    steps = list(a.core.recorder.record_steps)
    with open(a.checkpoints.journal, "ab") as fh:
        fh.write(b"\x80\x05torn")
    assert reread(tmp_path, cfg)["record_steps"] == steps
    with open(a.checkpoints.journal, "r+b") as fh:
        fh.truncate(a.checkpoints.size - 3)
    with pytest.raises(checkpoint.CheckpointError, match="journal"):
        checkpoint.read(checkpoint.path_for(tmp_path, "r1"), cfg)


def test_a_failed_save_makes_the_next_one_start_a_whole_new_journal(run, tmp_path, monkeypatch):
    cfg, frames, make = run
    a = saved_at_80(make, frames)
    feed(a, frames[80:])
    real = checkpoint.write

    def full_disk(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint, "write", full_disk)
    with pytest.raises(OSError):
        a.checkpoints.save(a)
    assert a.checkpoints.journal is None
    monkeypatch.setattr(checkpoint, "write", real)
    a.checkpoints.save(a)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r1.ckpt", a.checkpoints.journal.name]
    got = reread(tmp_path, cfg)
    assert got["record_steps"] == a.core.recorder.record_steps
