"""Compile the filter's kernels and the fusion's kernels once: ``python -m swarm.core.warm``.

numba compiles ``swarm.core.kernel`` and ``swarm.core.fusion.kernel_median`` (with
``kernel_stack`` and ``kernel_reweight``, the rest of an MP/TMP fusion round) on their first
call and caches the machine code (``cache=True``; docs/design.md). A cold compile takes ~20 s
(the median kernel ~3 s more) on a 2-core machine (longer under load), so many robot processes
starting at once on a fresh install would each pay it.
Running this once after installing (``.ci/run`` and the README's set-up do) fills the cache:
every later process loads it in ~1 s.
"""
from __future__ import annotations

import time

import numpy as np

from swarm.core import fastslam2, kernel
from swarm.core.fusion.rules import RULES
from swarm.core.fusion.types import RobotMap
from swarm.core.fusion.weiszfeld import weiszfeld
from swarm.core.motion import BicycleModel, UnicycleModel
from swarm.core.params import Params
from swarm.core.particles import draw_epoch, init_particles, stratified_indices


def warm() -> float:
    """Call every kernel (both motion models' predict, an epoch with new and with mapped
    landmarks, stratified resampling, the mean pose) on a few particles, the Weiszfeld kernel on two
    point sets and an MP round of two robots' maps (the stack and reweighting kernels);
    returns the seconds it took."""
    t0 = time.perf_counter()
    p, rng = Params(particles=8), np.random.default_rng(0)
    z, ids = np.array([[5.0, 0.1], [7.0, -0.4]]), np.array([0, 1], dtype=np.int64)
    for motion in (BicycleModel(p.wheelbase), UnicycleModel()):
        ps = init_particles(p.particles, np.zeros(3), 2)
        for _ in range(2):  # first: new landmarks; second: mapped ones
            ps = fastslam2.predict(ps, np.array([1.0, 0.01]), p.dt, motion, p.Q)
            ps = fastslam2.observe(ps, z, ids, 1, p.R, 1.0, draw_epoch(rng, p.particles))
    stratified_indices(np.full(4, 0.25), rng.random(4))
    kernel.pose_mean(np.full(4, 0.25), np.zeros((4, 3)))
    kernel.position_cov(np.full(4, 0.25), np.zeros((4, 3)), np.zeros(2))  # robot sightings' tracks
    px, py = rng.normal(size=(2, 2, 5))  # two sets of 5 points [m], the weighted mean as start
    weiszfeld(px, py, np.full((2, 5), 0.2), np.stack((px.mean(1), py.mean(1)), axis=1), 1e-4, 100)
    _warm_fusion(rng)
    return time.perf_counter() - t0


def _warm_fusion(rng: np.random.Generator) -> None:
    """One MP round (``kernel_stack``, ``kernel_reweight``) on two robots' maps of 2 landmarks x
    4 particles, float32 positions as on the wire (every merging of ``stack.Merge`` calls the
    kernels with the same argument types)."""
    maps = [RobotMap(name, np.full(4, 0.25), np.arange(2), rng.normal(size=(2, 4, 2)).astype(np.float32),
                     np.tile(np.eye(2), (2, 1, 1)), np.zeros(2, dtype=np.int64)) for name in ("a", "b")]
    RULES["mp"](maps)


if __name__ == "__main__":
    print(f"cslam: filter and fusion kernels ready in {warm():.1f} s")
