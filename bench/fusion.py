"""Benchmark: milliseconds per fusion round, per rule, for 2 and 5 robots.

Run with ``python bench/fusion.py`` (from the repo root) [--landmarks 35]
[--particles 100] [--repeats 30] [--steps 3000] [--no-realistic]. Two kinds of maps:

- random: 35 landmarks seen by every robot, each robot's estimate of a landmark
  drifted by ~0.5 m, particle clouds of 0.05-0.4 m spread, random particle weights,
  float32 positions as on the wire. No two particles coincide: the worst case for the
  duplicate merging of ``swarm.core.fusion.stack``.
- realistic: real FastSLAM 2.0 summaries (``FastSLAM2.summary``) of the swarm-5
  scenario after --steps steps (simulated at start-up, ~30 s, nothing cached on disk),
  the 35 landmarks seen by the most of the robots taking part (the first 2 or all 5 by
  name), 100 particles each. After resampling most particles carry identical copies
  of a landmark; the distinct points per landmark and robot are printed.

Prints the median wall time and the median CPU time of the process over the repeats:
on a shared machine the wall time includes waiting for the CPU, the CPU time does not.
The last column times each round a second time with the numpy code that the compiled stack
and reweighting kernels replaced (their oracles: tests/stack_oracle.py for ``stack_maps``,
every rule; tests/reweight_oracle.py for the MP/TMP loop, with the compiled median) in
place of the kernels, interleaved repeat by repeat on the same inputs: the median of the
per-repeat ratios kernel / oracle (CPU time), the figure that survives a noisy machine; the
footer gives the largest difference of the fused positions between the two (0: the kernels
add in numpy's order). Target (issue 16): <= 1 ms per mp round, 5 robots x 100 particles,
35 landmarks.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import reweight_oracle  # noqa: E402
import stack_oracle  # noqa: E402

from swarm.core.fusion import baselines as baselines_module  # noqa: E402
from swarm.core.fusion import rules as rules_module  # noqa: E402
from swarm.core.fusion.rules import RULES, SHARED_FRAME_RULES, FusionParams  # noqa: E402
from swarm.core.fusion.types import RobotMap  # noqa: E402

ROBOT_COUNTS = (2, 5)


def synthetic_maps(rng: np.random.Generator, robots: int, landmarks: int,
                   particles: int) -> list[RobotMap]:
    """``robots`` RobotMaps of the same ``landmarks`` with ``particles`` particles each."""
    truth = rng.uniform(-50.0, 50.0, (landmarks, 2))
    maps = []
    for c in range(robots):
        drift = rng.normal(0.0, 0.5, (landmarks, 1, 2))
        spread = rng.uniform(0.05, 0.4, (landmarks, 1, 1))
        positions = truth[:, None] + drift + spread * rng.normal(size=(landmarks, particles, 2))
        weights = rng.random(particles)
        maps.append(RobotMap(f"robot{c}", weights / weights.sum(), np.arange(landmarks),
                             positions.astype(np.float32),
                             np.tile(np.eye(2) * 0.01, (landmarks, 1, 1)),
                             rng.integers(0, 4000, landmarks)))
    return maps


def fastslam_summaries(steps: int, particles: int, seed: int = 1) -> list[RobotMap]:
    """The swarm-5 robots' ``FastSLAM2.summary`` after ``steps`` steps (one simulation)."""
    from sim.builtins import builtin
    from sim.world import World
    from swarm.core.robot import filter_rng
    from swarm.core.filter import FastSLAM2

    sc = dataclasses.replace(builtin("swarm-5"), steps=steps)
    if sc.params.particles != particles:
        sc = dataclasses.replace(sc, params=sc.params.replace(particles=particles))
    world = World(sc, seed)
    filters = {r.id: FastSLAM2(sc.params, r.start, filter_rng(seed, i), capacity=len(sc.landmarks))
               for i, r in enumerate(sc.robots)}
    while not world.done():
        for rid, frame in world.advance().items():
            filters[rid].step(frame)
    return [f.summary(rid) for rid, f in sorted(filters.items())]


def restrict(maps: list[RobotMap], landmarks: int) -> list[RobotMap]:
    """The maps cut to the ``landmarks`` ids seen by the most of them (ties: lower id)."""
    ids, count = np.unique(np.concatenate([m.ids for m in maps]), return_counts=True)
    keep = np.sort(ids[np.lexsort((ids, -count))[:landmarks]])
    out = []
    for m in maps:
        rows = np.flatnonzero(np.isin(m.ids, keep))
        out.append(RobotMap(m.robot, m.weights, m.ids[rows], m.positions[rows],
                            m.covariances[rows], m.first_seen[rows]))
    return out


def distinct_points(maps: list[RobotMap]) -> np.ndarray:
    """Number of distinct particle positions of every (robot, landmark) pair."""
    return np.array([len(np.unique(m.positions[l], axis=0)) for m in maps
                     for l in range(m.ids.size)])  # noqa: E741  (l: a landmark, as in the paper)


@contextlib.contextmanager
def oracle_median():
    """Within the block the fusion rules run the numpy code the stack and reweighting kernels
    replaced (``stack_maps`` of every rule, the MP/TMP reweighting loop)."""
    saved = rules_module.stack_maps, baselines_module.stack_maps, rules_module._reweight
    rules_module.stack_maps = baselines_module.stack_maps = stack_oracle.stack_maps
    rules_module._reweight = reweight_oracle.reweight
    try:
        yield
    finally:
        rules_module.stack_maps, baselines_module.stack_maps, rules_module._reweight = saved


def _timed(rule, maps, params) -> tuple[float, float, object]:
    """(wall, CPU) seconds of one ``rule(maps, params)``, and its result."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = rule(maps, params)
    return time.perf_counter() - t0, time.process_time() - c0, out


def time_rule(rule, maps: list[RobotMap], params: FusionParams,
              repeats: int) -> tuple[float, float, float, float, float]:
    """Median (wall, CPU) ms of ``rule(maps, params)`` over ``repeats``, the median CPU ms of
    the oracle, the median ratio of the CPU times kernel / oracle of the same repeats, and the
    largest difference of the fused positions between the two [m]."""
    with oracle_median():
        want = rule(maps, params)  # warm-up
    got = rule(maps, params)
    wall, cpu, ratio, oracle = [], [], [], []
    for _ in range(repeats):
        w, c, _ = _timed(rule, maps, params)
        with oracle_median():
            _, c_oracle, _ = _timed(rule, maps, params)
        wall.append(w)
        cpu.append(c)
        oracle.append(c_oracle)
        ratio.append(c / c_oracle if c_oracle > 0 else np.nan)
    diff = float(np.abs(got.positions - want.positions).max(initial=0.0))
    return (1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu)), 1e3 * float(np.median(oracle)),
            float(np.nanmedian(ratio)), diff)


def table(title: str, maps: dict[int, list[RobotMap]], repeats: int) -> None:
    """Print rule x robots -> median wall (CPU) ms per round, the oracle's CPU ms, kernel / oracle."""
    params = FusionParams()
    print(f"{title}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'rule':8s}" + "".join(f"{f'{c} robots':>18s}{'oracle':>8s}{'k/oracle':>10s}" for c in maps))
    largest = 0.0
    for name, rule in RULES.items():
        if name in SHARED_FRAME_RULES:  # ddf fuses the robots' marginals, which these maps lack
            continue
        cells = [time_rule(rule, m, params, repeats) for m in maps.values()]
        largest = max([largest] + [diff for *_, diff in cells])
        print(f"{name:8s}" + "".join(f"{f'{wall:7.2f} ({cpu:.2f})':>18s}{oracle:8.2f}{ratio:10.2f}"
                                     for wall, cpu, oracle, ratio, _ in cells))
    print(f"largest |fused position kernel - oracle|: {largest:.2e} m")


def run(landmarks: int, particles: int, repeats: int, steps: int, realistic: bool = True,
        seed: int = 0) -> None:
    """Print the tables for the random and (if ``realistic``) the FastSLAM maps."""
    rng = np.random.default_rng(seed)
    random_maps = {c: synthetic_maps(rng, c, landmarks, particles) for c in ROBOT_COUNTS}
    print(f"{landmarks} landmarks, {particles} particles/robot, {repeats} repeats: "
          "ms per fusion round, median wall (CPU)")
    table("random maps", random_maps, repeats)
    if not realistic:
        return
    t0 = time.perf_counter()
    everyone = fastslam_summaries(steps, particles)
    real = {c: restrict(everyone[:c], landmarks) for c in ROBOT_COUNTS}
    for c, maps in real.items():
        d = distinct_points(maps)
        seen_by = np.bincount(np.unique(np.concatenate([m.ids for m in maps]),
                                        return_counts=True)[1])
        print(f"swarm-5 step {steps}, {c} robots: {sum(m.ids.size for m in maps)} "
              f"(robot, landmark) pairs, landmarks seen by 1..{c} robots {seen_by[1:].tolist()}; "
              f"distinct points per pair median {np.median(d):.0f} mean {d.mean():.1f} "
              f"max {d.max()}")
    table(f"realistic maps (FastSLAM 2.0, simulated in {time.perf_counter() - t0:.0f} s)",
          real, repeats)


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--landmarks", type=int, default=35)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--no-realistic", dest="realistic", action="store_false")
    args = parser.parse_args(argv)
    run(args.landmarks, args.particles, args.repeats, args.steps, args.realistic)


if __name__ == "__main__":
    main()
