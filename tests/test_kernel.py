"""The compiled core (swarm.core.kernel) against the per-particle oracle (tests/reference_fastslam2.py)
under the same EpochDraws: new landmarks, mapped ones, mixed, resampling, K = 1, duplicates as the
filter drops them; the compiled predict against the oracle and the numpy motion models.

Tolerance of one epoch: ``test_fastslam2.assert_same_state`` with rtol 1e-10 (positions 1e-12 m,
log-weights 1e-10; measured at most 5e-16 m, 3e-13 and 2e-14 relative); the multi-epoch runs of
test_fastslam2 keep rtol 1e-7 (measured over 400 steps: 2e-13 m, log-weights 5e-11).  Not bit for
bit: the oracle uses the information form of the proposal and LAPACK where the kernel uses the
Kalman form and closed forms.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import reference_fastslam2 as ref
from test_fastslam2 import assert_same_state, random_spd
from swarm.core import fastslam2
from swarm.core.filter import FastSLAM2
from swarm.core.frames import Frame
from swarm.core.motion import BicycleModel, UnicycleModel
from swarm.core.params import Params
from swarm.core.particles import ParticleSet, draw_epoch, init_particles

R = Params().R
TIGHT = 1e-10  # rtol of one epoch against the oracle


def mapped_state(seed: int, n: int, m: int, mapped: int) -> tuple[ParticleSet, np.ndarray]:
    """n particles near the origin with a predict's pose covariance and uneven weights, landmarks
    0..mapped-1 of m slots mapped (per-particle jitter), and the true landmark positions (m, 2)."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-1.3, 1.3, m)
    truth = np.column_stack([np.cos(ang), np.sin(ang)]) * rng.uniform(4.0, 20.0, (m, 1))
    ps = init_particles(n, np.zeros(3), m)
    seen = np.arange(m) < mapped
    return dataclasses.replace(
        ps, pose=rng.normal(0, [0.02, 0.02, 0.002], (n, 3)), pose_cov=random_spd(rng, (n,), 3, 0.01),
        logw=np.log(rng.dirichlet(np.full(n, 20.0))), lm_mean=truth + rng.normal(0, 0.02, (n, m, 2)),
        lm_cov=random_spd(rng, (n, m), 2, 0.05), seen=seen, first_seen=np.where(seen, 0, -1)), truth


def observe_both(ps, truth, order, seed, neff_ratio=0.75):
    """The kernel's and the oracle's epoch on landmarks ``order`` with the same draws; returns
    (kernel state, oracle particles, kernel stats, oracle stats)."""
    rng = np.random.default_rng(seed + 100)
    ids = np.asarray(order)
    d = truth[ids]
    z = np.column_stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0])])
    z += rng.normal(0, [0.1, 0.01], z.shape)
    Rk = np.tile(R, (len(ids), 1, 1)) * rng.uniform(0.5, 2.0, (len(ids), 1, 1))  # one R per observation
    draws = draw_epoch(rng, ps.n)
    got, want = {}, {}
    out = fastslam2.observe(ps, z, ids, 7, Rk, neff_ratio, draws, got)
    parts = ref.ref_observe(ref.from_particle_set(ps), z, ids, 7, Rk, neff_ratio, draws, want)
    return out, parts, got, want


CASES = {  # name: (landmark slots, mapped, observed ids in sensor order, neff_ratio)
    "new only": (6, 0, [2, 0, 5, 1], 0.75),
    "mapped only": (8, 8, [3, 0, 7, 1, 5, 2], 0.75),
    "mixed": (8, 4, [5, 0, 3, 6, 1, 7], 0.75),
    "resampling": (8, 6, [0, 1, 2, 3, 4, 5], 2.0),
    "K = 1 mapped": (3, 3, [1], 0.75),
    "K = 1 new": (3, 2, [2], 0.75),
}


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("case", list(CASES))
def test_epoch_equals_per_particle_reference(case, seed):
    m, mapped, order, neff_ratio = CASES[case]
    ps, truth = mapped_state(seed, 30, m, mapped)
    out, parts, got, want = observe_both(ps, truth, order, seed, neff_ratio)
    assert_same_state(out, parts, f"{case}, seed {seed}", rtol=TIGHT)
    for key in ("mapped", "new", "resampled"):
        assert got.get(key, 0) == want.get(key, 0), key
    if got.get("mapped"):
        assert got["resampled"] == int(got["neff"] < neff_ratio * 30)


def test_cases_cover_both_resampling_branches():
    """Over the seeds of "mapped only", the Neff test goes both ways (so the equality above covers both)."""
    m, mapped, order, neff_ratio = CASES["mapped only"]
    done = {observe_both(*mapped_state(seed, 30, m, mapped), order, seed, neff_ratio)[2]["resampled"]
            for seed in range(4)}
    assert done == {0, 1}


def test_epoch_resamples_when_weights_degenerate():
    """Observations far from what most particles predict: Neff collapses below 0.75 N and the
    kernel resamples by itself (not forced by neff_ratio > 1), as the oracle does."""
    ps, truth = mapped_state(5, 40, 4, 4)
    ps = dataclasses.replace(ps, lm_mean=ps.lm_mean + np.random.default_rng(6).normal(0, 1.0, ps.lm_mean.shape))
    out, parts, got, want = observe_both(ps, truth, [0, 1, 2, 3], 5)
    assert got["resampled"] == want["resampled"] == 1 and got["neff"] < 0.75 * 40
    assert_same_state(out, parts, "degenerate", rtol=TIGHT)


def test_epoch_writes_no_input():
    ps, truth = mapped_state(7, 20, 6, 3)
    ps = dataclasses.replace(ps, held=np.random.default_rng(7).normal(size=(20, 2, 3)))  # robot sightings' poses
    before = {f.name: getattr(ps, f.name).copy() for f in dataclasses.fields(ps)}
    observe_both(ps, truth, [0, 4, 1, 5], 7, neff_ratio=2.0)
    for name, arr in before.items():
        np.testing.assert_array_equal(getattr(ps, name), arr, err_msg=name)


def test_duplicate_ids_are_dropped_by_the_filter_and_refused_by_observe():
    """The filter keeps the first of repeated ids, in sensor order; the epoch then equals the
    oracle on the de-duplicated observations.  ``observe`` itself refuses duplicates."""
    p = Params(particles=25)
    ps, truth = mapped_state(8, 25, 5, 3)
    filt = FastSLAM2(p, np.zeros(3), np.random.default_rng(9), capacity=5)
    filt.state = ps
    ids = np.array([3, 1, 3, 0, 1])
    d = truth[ids]
    z = np.column_stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0])]) + [0.05, 0.0]
    z[2] += [0.4, 0.1]  # the repeated reading differs, so taking it instead would show
    control = np.array([1.0, 0.05])
    filt.step(Frame("r1", 1, 0.025, 0.025, control, True, z, ids))
    assert filt.duplicates_dropped == 2
    parts = ref.ref_predict(ref.from_particle_set(ps), control, 0.025, p.wheelbase, p.Q)
    parts = ref.ref_observe(parts, z[[0, 1, 3]], ids[[0, 1, 3]], 1, p.R, p.neff_ratio,
                            draw_epoch(np.random.default_rng(9), 25))
    assert_same_state(filt.state, parts, "deduplicated", rtol=TIGHT)
    with pytest.raises(ValueError, match="unique"):
        fastslam2.observe(ps, z, ids, 1, p.R, p.neff_ratio, draw_epoch(np.random.default_rng(9), 25))


class NumpyBicycle(BicycleModel):
    """The same vehicle through the numpy path of ``fastslam2.predict`` (not its exact type)."""


class NumpyUnicycle(UnicycleModel):
    """The same unicycle through the numpy path of ``fastslam2.predict``."""


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_predict_equals_reference_and_motion_models(seed):
    rng = np.random.default_rng(seed)
    ps, _ = mapped_state(seed, 15, 2, 0)
    Q = random_spd(rng, (), 2, 0.05)
    u, dt = np.array([rng.uniform(-3, 3), rng.uniform(-0.5, 0.5)]), float(rng.uniform(0.01, 0.5))
    got = fastslam2.predict(ps, u, dt, BicycleModel(2.5), Q)
    parts = ref.ref_predict(ref.from_particle_set(ps), u, dt, 2.5, Q)
    np.testing.assert_allclose(got.pose, [p["xv"] for p in parts], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got.pose_cov, [p["Pv"] for p in parts], rtol=1e-12, atol=1e-16)
    for fast, plain in ((BicycleModel(2.5), NumpyBicycle(2.5)), (UnicycleModel(), NumpyUnicycle())):
        a, b = fastslam2.predict(ps, u, dt, fast, Q), fastslam2.predict(ps, u, dt, plain, Q)
        np.testing.assert_allclose(a.pose, b.pose, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(a.pose_cov, b.pose_cov, rtol=1e-12, atol=1e-16)
        assert a.lm_mean is ps.lm_mean and a.logw is ps.logw  # predict leaves the map alone


def test_kernel_is_deterministic_bit_for_bit():
    ps, truth = mapped_state(11, 30, 8, 5)
    a = observe_both(ps, truth, [0, 6, 2, 7, 4], 11)[0]
    b = observe_both(ps, truth, [0, 6, 2, 7, 4], 11)[0]
    for f in dataclasses.fields(a):
        assert np.array_equal(getattr(a, f.name), getattr(b, f.name)), f.name


@pytest.mark.parametrize("seed", [0, 1])
def test_pose_mean_equals_the_numpy_formula(seed):
    """kernel.pose_mean against the weighted mean and circular mean written with numpy, on
    headings around +-pi (where a plain mean of angles would be wrong) and uneven weights."""
    from swarm.core import kernel

    rng = np.random.default_rng(seed)
    pose = np.column_stack([rng.normal(3, 2, 50), rng.normal(-1, 2, 50), np.pi + rng.normal(0, 0.3, 50)])
    pose[:, 2] = (pose[:, 2] + np.pi) % (2 * np.pi) - np.pi
    w = rng.random(50)
    w /= w.sum()
    expected = [w @ pose[:, 0], w @ pose[:, 1], np.arctan2(w @ np.sin(pose[:, 2]), w @ np.cos(pose[:, 2]))]
    got = kernel.pose_mean(w, pose)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert abs(abs(got[2]) - np.pi) < 0.2  # the circular mean stays near +-pi
