"""Benchmark: milliseconds per fusion round, per rule, for 2 and 5 robots.

Run with ``python bench/fusion.py`` (from the repo root) [--landmarks 35]
[--particles 100] [--repeats 30]. Maps are synthetic: 35 landmarks seen by every
robot, each robot's estimate of a landmark drifted by ~0.5 m, particle clouds of
0.05-0.4 m spread, random particle weights, float32 positions as on the wire.
Prints the median wall time and the median CPU time of the process over the repeats:
on a shared machine the wall time includes waiting for the CPU, the CPU time does not.
Target: < 5 ms per round, 5 robots x 100 particles, 35 landmarks.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm.fusion.rules import RULES, FusionParams  # noqa: E402
from swarm.fusion.types import RobotMap  # noqa: E402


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


def time_rule(rule, maps: list[RobotMap], params: FusionParams,
              repeats: int) -> tuple[float, float]:
    """(wall, CPU) median time of ``rule(maps, params)`` in ms over ``repeats``."""
    rule(maps, params)  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        rule(maps, params)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def run(landmarks: int, particles: int, repeats: int, seed: int = 0) -> None:
    """Print a table: rule x robots -> median wall (CPU) ms per round."""
    rng = np.random.default_rng(seed)
    params = FusionParams()
    robot_counts = (2, 5)
    maps = {c: synthetic_maps(rng, c, landmarks, particles) for c in robot_counts}
    print(f"{landmarks} landmarks, {particles} particles/robot, {repeats} repeats: "
          "ms per fusion round, median wall (CPU)")
    print(f"{'rule':8s}" + "".join(f"{f'{c} robots':>18s}" for c in robot_counts))
    for name, rule in RULES.items():
        cells = [time_rule(rule, maps[c], params, repeats) for c in robot_counts]
        print(f"{name:8s}" + "".join(f"{f'{wall:7.2f} ({cpu:.2f})':>18s}" for wall, cpu in cells))


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--landmarks", type=int, default=35)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    run(args.landmarks, args.particles, args.repeats)


if __name__ == "__main__":
    main()
