"""What a robot's checkpoint costs as its run grows: a whole snapshot against the journal.

Run from the repo root: ``python bench/checkpoint_cost.py [--scenario NAME_OR_JSON] [--steps 8000]``
(default swarm-8; a JSON file such as ``sim.designs.swarm(32)`` written out works too).

One robot (``r1``) of the scenario runs its frames in this process (``RobotNode`` without a
session, as ``cslam robot`` builds it) and records, at every fusion round, the fused map of
each of ``--methods`` (the robot's own local map as a fused map of every robot of the scenario: a real one's size).
Every ``--every`` steps (``cslam robot --checkpoint-every``'s default) it is checkpointed both
ways into two state dirs: ``checkpoint.write(snapshot)`` (the whole record, as before the
journal) and ``CheckpointWriter.save`` (the head plus the rounds since the last save). Printed:
per tenth of the run, the step, the median ms of each save over that tenth and the bytes each
wrote at its last save, then the CPU seconds each way spent in all; machine load beside it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.builtins import load as load_scenario  # noqa: E402
from sim.world import World  # noqa: E402
from swarm.core.fusion.types import FusedMap  # noqa: E402
from swarm.node import checkpoint  # noqa: E402
from swarm.node.config import LOCKSTEP  # noqa: E402
from swarm.node.robot import RobotNode, scenario_robot  # noqa: E402


def as_fused(node, robots: tuple[str, ...]) -> FusedMap:
    """The robot's local map as a FusedMap of ``robots`` (L landmarks, equal weights (L, C))."""
    m = node.core.filter.local_map()
    n, c = len(m.ids), len(robots)
    return FusedMap(np.asarray(m.ids), np.asarray(m.xy), robots, np.full((n, c), 1.0 / c), np.zeros(n, np.int64))


def timed_cpu(fn) -> float:
    """CPU ms of ``fn()``."""
    c0 = time.process_time()
    fn()
    return 1e3 * (time.process_time() - c0)


def main(argv: list[str] | None = None) -> None:
    """Run the robot and print the two saves' costs."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="swarm-8")
    ap.add_argument("--steps", type=int, default=8000)
    ap.add_argument("--every", type=int, default=100, help="steps between checkpoints")
    ap.add_argument("--methods", default="mp,tmp")
    args = ap.parse_args(argv)
    methods = tuple(args.methods.split(","))
    sc = load_scenario(args.scenario, args.steps)
    whole_dir, journal_dir = (Path(tempfile.mkdtemp(prefix=f"cslam-ckpt-{k}-")) for k in ("whole", "journal"))
    node = RobotNode(None, scenario_robot(sc, 0, 1, "bench", methods, LOCKSTEP, state_dir=str(journal_dir)))
    world, rows, tenth = World(sc, 1), [], max(1, args.steps // 10)
    robots = tuple(r.id for r in sc.robots)
    print(f"{args.scenario}, r1, {args.steps} steps, checkpoint every {args.every}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    whole_ms, journal_ms = [], []
    for step in range(1, args.steps + 1):
        node.core.on_frame(world.advance()["r1"])
        rec = node.core.recorder
        if rec.record_steps and rec.record_steps[-1] == step:
            for m in methods:
                rec.fused_map(step, m, as_fused(node, robots))
        if step % args.every == 0:
            whole_ms.append(timed_cpu(lambda: checkpoint.write(checkpoint.path_for(whole_dir, "r1"),
                                                               checkpoint.snapshot(node))))
            journal_ms.append(timed_cpu(lambda: node.checkpoints.save(node)))
        if step % tenth == 0 and whole_ms:
            k = max(1, tenth // args.every)
            row = {"step": step, "rounds": len(rec.record_steps),
                   "whole_ms": round(float(np.median(whole_ms[-k:])), 2),
                   "journal_ms": round(float(np.median(journal_ms[-k:])), 2),
                   "whole_bytes": checkpoint.path_for(whole_dir, "r1").stat().st_size,
                   "journal_head_bytes": checkpoint.path_for(journal_dir, "r1").stat().st_size,
                   "journal_bytes": node.checkpoints.size}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(json.dumps({"saves": len(whole_ms), "whole_cpu_s": round(sum(whole_ms) / 1e3, 2),
                      "journal_cpu_s": round(sum(journal_ms) / 1e3, 2),
                      "last_ratio": round(rows[-1]["whole_ms"] / rows[-1]["journal_ms"], 1)}))


if __name__ == "__main__":
    main()
