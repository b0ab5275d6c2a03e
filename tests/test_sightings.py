"""Robot sightings (``swarm.core.sightings``): the likelihood against a per-particle oracle, the held
poses following resampling, the weighing of a robot's particles by a peer's track, and each way a
sighting is left out (excluded peer, no track near its time, the gate, waiting too long)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.core import fastslam2
from swarm.core.frames import Frame
from swarm.core.fusion.types import Track
from swarm.core.particles import draw_epoch, init_particles
from swarm.core.robot_sightings import TrackLog
from swarm.core.sightings import SightingParams, Sightings, position_spread, sighting_loglik

R = np.diag([0.15 ** 2, 0.03 ** 2])


def _oracle(x: np.ndarray, p_b: np.ndarray, P_b: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """One particle, written out: h = (|p_b - x|, atan2 - phi); S = H P_b H^T + R; log N(z; h, S)."""
    dx, dy = p_b[0] - x[0], p_b[1] - x[1]
    r = np.hypot(dx, dy)
    h = np.array([r, np.arctan2(dy, dx) - x[2]])
    H = np.array([[dx / r, dy / r], [-dy / r ** 2, dx / r ** 2]])
    S = H @ P_b @ H.T + R
    nu = z - h
    nu[1] = (nu[1] + np.pi) % (2 * np.pi) - np.pi
    m2 = float(nu @ np.linalg.solve(S, nu))
    return -0.5 * m2 - 0.5 * np.log(np.linalg.det(S)), m2


def test_loglik_equals_the_per_particle_oracle():
    rng = np.random.default_rng(3)
    held = np.column_stack([rng.normal(0, 1, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    p_b, A = np.array([2.5, -1.0]), rng.normal(0, 0.2, (2, 2))
    P_b, z = A @ A.T + 0.01 * np.eye(2), np.array([2.7, 3.1])
    ll, m2 = sighting_loglik(held, p_b, P_b, z, R)
    want = np.array([_oracle(x, p_b, P_b, z) for x in held])
    assert np.allclose(ll, want[:, 0], rtol=0, atol=1e-10) and np.allclose(m2, want[:, 1], rtol=0, atol=1e-9)


def test_held_poses_follow_their_particles_through_resampling():
    """Tag particle i's held pose with i; after an epoch that resamples, each particle's tag names the
    ancestor whose untouched landmark it carries."""
    rng = np.random.default_rng(5)
    ps = init_particles(40, np.zeros(3), capacity=3)
    ps = dataclasses.replace(ps, pose=ps.pose + rng.normal(0, 0.5, (40, 3)) * [1, 1, 0.2],
                             lm_mean=rng.normal(0, 1, (40, 3, 2)), seen=np.array([True, True, False]),
                             held=np.repeat(np.arange(40.0)[:, None, None], 3, axis=2).reshape(40, 1, 3))
    ps = dataclasses.replace(ps, lm_cov=np.tile(0.01 * np.eye(2), (40, 3, 1, 1)))
    stats: dict = {}
    out = fastslam2.observe(ps, np.array([[1.0, 0.3]]), np.array([0]), 1, R, 1.0, draw_epoch(rng, 40), stats)
    assert stats["resampled"] == 1
    tags = out.held[:, 0, 0].astype(int)
    assert len(set(tags)) < 40  # some ancestors were copied, some dropped
    assert np.array_equal(out.lm_mean[:, 1], ps.lm_mean[tags, 1])  # landmark 1 was not observed


def _spread_headings(n: int = 200) -> tuple:
    """A robot at the origin unsure of its heading (+-0.4 rad), a peer truly 3 m ahead at (3, 0)."""
    rng = np.random.default_rng(11)
    ps = init_particles(n, np.zeros(3))
    ps = dataclasses.replace(ps, pose=np.column_stack([np.zeros(n), np.zeros(n), rng.uniform(-0.4, 0.4, n)]))
    frame = Frame("r1", 1, 10.0, 0.1, np.zeros(2), robots_seen=("r2",), z_robots=np.array([[3.0, 0.0]]))
    track = Track(np.array([9.9, 10.05]), np.array([[3.0, 0.0], [3.0, 0.0]]), np.zeros((2, 2, 2)))
    return ps, frame, track


def _apply(s: Sightings, ps, now: float = 10.1, trusted=lambda r: True):
    return s.apply(ps, now, trusted, lambda z: R, 0.5, np.random.default_rng(2))


def test_a_peers_track_turns_the_particles_to_the_heading_it_implies():
    ps, frame, track = _spread_headings()
    s = Sightings(SightingParams(sigma_floor=0.1))
    ps = s.hold(ps, frame)
    assert _apply(s, ps) is ps and len(s.waiting) == 1  # no track yet: it waits
    s.take_track("r2", track)
    out = _apply(s, ps)
    before = np.sqrt(ps.weights() @ ps.pose[:, 2] ** 2)
    after = np.sqrt(out.weights() @ out.pose[:, 2] ** 2)
    assert s.counts["applied"] == 1 and not s.waiting and sorted(s.free) == [0, 1, 2, 3]  # its slot is free again
    assert after < 0.4 * before  # RMS heading error shrinks: 0.23 -> ~0.05 rad


@pytest.mark.parametrize("case, outcome", [("excluded", "excluded"), ("far", "gated"), ("old", "untracked"),
                                           ("never", "expired")])
def test_a_sighting_is_left_out_and_counted(case, outcome):
    ps, frame, track = _spread_headings()
    s = Sightings()
    ps = s.hold(ps, frame)
    if case == "far":  # the peer's track 6 m from where r1 sees it
        track = dataclasses.replace(track, xy=track.xy + [0.0, 6.0])
    if case == "old":  # the track's last frame before t is 2 s old
        track = Track(np.array([8.0, 10.5]), track.xy, track.cov)
    if case != "never":
        s.take_track("r2", track)
    out = _apply(s, ps, now=25.0 if case == "never" else 10.1,
                 trusted=(lambda r: r != "r2") if case == "excluded" else (lambda r: True))
    assert s.counts[outcome] == 1 and s.counts["applied"] == 0 and not s.waiting
    assert np.array_equal(out.logw, ps.logw)


def test_tracks_keep_what_a_waiting_sighting_needs_and_the_checkpoint_round_trips():
    s = Sightings(SightingParams(max_wait_s=2.0))
    s.take_track("r2", Track(np.arange(0.0, 5.0, 0.5), np.zeros((10, 2)), np.zeros((10, 2, 2))))
    ps, frame, _ = _spread_headings(10)
    s.hold(ps, dataclasses.replace(frame, t=1.2))
    s.take_track("r2", Track(np.arange(5.0, 10.0, 0.5), np.zeros((10, 2)), np.zeros((10, 2, 2))))
    t = s.tracks["r2"].t
    assert t[0] == 1.0 and t[-1] == 9.5  # kept from the frame before the waiting sighting (1.2 s) on
    s.waiting.clear()
    s.take_track("r2", Track(np.array([10.0]), np.zeros((1, 2)), np.zeros((1, 2, 2))))
    assert s.tracks["r2"].t[0] == 8.0  # nothing waits: max_wait_s before the newest frame
    again = Sightings()
    again.load_state_dict(s.state_dict())
    assert np.array_equal(again.tracks["r2"].t, s.tracks["r2"].t) and again.counts == s.counts


def test_track_log_hands_over_the_frames_since_the_last_take():
    log, rng = TrackLog(), np.random.default_rng(1)
    pose, w = rng.normal(0, 1, (30, 3)), np.full(30, 1 / 30)
    xy = w @ pose[:, :2]
    for t in (0.1, 0.2, 0.2, 0.3):  # a repeated time is kept once
        log.add(t, xy, position_spread(w, pose, xy))
    got = log.take()
    assert np.array_equal(got.t, [0.1, 0.2, 0.3]) and log.take() is None
    assert np.allclose(got.cov[0], np.cov(pose[:, :2].T, bias=True), atol=1e-12)


def test_the_summary_line_adds_up_the_robots_sightings():
    from swarm.report.table import sighting_lines

    counts = {"r1": {"held": 10, "applied": 7, "excluded": 0, "untracked": 1, "gated": 0, "expired": 0},
              "r2": {"held": 5, "applied": 2, "excluded": 0, "untracked": 0, "gated": 2, "expired": 0}}
    assert sighting_lines(counts) == ["sightings: 9 of 15 applied (1 untracked, 2 gated, 3 still waiting at the end)"]
    assert sighting_lines(None) == [] and sighting_lines({}) == []


@pytest.mark.parametrize("kind, extra", [("offset", dict(dx=5.0, dy=-1.0)), ("drift", dict(vx=1e-3, vy=0.0)),
                                         ("rotate", dict(angle=np.pi / 2, cx=10.0, cy=20.0)),
                                         ("noise", dict(sigma=2.0))])
def test_a_faulty_robot_publishes_its_track_corrupted_as_its_map(kind, extra):
    """A faulty robot lies about where it was as about its landmarks (``swarm.core.faults``); the map's
    own draws are those it gets without a track (noise: the track's are drawn last)."""
    from swarm.core.faults import Fault, corrupt
    from swarm.core.fusion.types import RobotMap, local_estimates

    rng = np.random.default_rng(41)
    n, ell, T = 8, 4, 6
    m = RobotMap("r3", np.full(n, 1 / n), np.arange(ell), rng.normal(size=(ell, n, 2)) * 0.1 + 30.0,
                 np.tile(np.diag([0.04, 0.01]), (ell, 1, 1)), np.zeros(ell, np.int64))
    track = Track(np.arange(T) * 0.1, rng.uniform(0, 50, (T, 2)), np.tile(np.diag([0.09, 0.01]), (T, 1, 1)))
    fault, truth = Fault("r3", kind, from_step=100, **extra), np.full((ell, 2), 30.0)
    plain = corrupt(m, fault, truth, np.random.default_rng(5), step=600)
    bad = corrupt(dataclasses.replace(m, track=track), fault, truth, np.random.default_rng(5), step=600)
    np.testing.assert_array_equal(bad.positions, plain.positions)
    moved = bad.track.xy - track.xy
    if kind == "offset":
        np.testing.assert_allclose(moved, [[5.0, -1.0]] * T)
    elif kind == "drift":
        np.testing.assert_allclose(moved, [[0.5, 0.0]] * T)  # v * (600 - 100), as the landmarks
        np.testing.assert_allclose(local_estimates(bad) - local_estimates(m), [[0.5, 0.0]] * ell, atol=1e-9)
    elif kind == "rotate":
        before, after = track.xy - [10.0, 20.0], bad.track.xy - [10.0, 20.0]
        np.testing.assert_allclose(after, np.stack([-before[:, 1], before[:, 0]], axis=1), atol=1e-9)
        np.testing.assert_allclose(bad.track.cov[0], np.diag([0.01, 0.09]), atol=1e-12)  # axes swap
    else:
        assert 0.5 < np.std(moved) < 4.0 and np.all(moved != 0)
    np.testing.assert_array_equal(bad.track.t, track.t)
