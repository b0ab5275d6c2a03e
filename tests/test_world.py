"""World model: integer step counter, observation epochs, sensor geometry, vehicle model."""
import numpy as np

from swarm.core.params import Params
from sim.sensor import observe, visible
from sim.builtins import builtin
from sim.world import World


def test_observation_every_fourth_step_by_integer_counting():
    sc = builtin("paper-square")
    world = World(sc, 1)
    observed = [world.advance()["r1"].observed for _ in range(400)]
    assert [k + 1 for k, o in enumerate(observed) if o] == list(range(4, 401, 4))
    assert world.step == 400


def test_sensor_range_and_front_half_plane():
    pose = np.array([0.0, 0.0, np.pi / 2])  # facing +y
    lms = np.array([[0, 10], [0, -10], [0, 29.9], [0, 30.1], [10, 0.1], [10, -0.1]], dtype=float)
    assert visible(pose, lms, 30.0).tolist() == [0, 2, 4]


def test_noise_free_observation_is_exact():
    p = Params(sigma_r=0.0, sigma_b=0.0)
    pose = np.array([1.0, 2.0, 0.3])
    z, ids = observe(pose, np.array([[11.0, 2.0]]), p, np.random.default_rng(0))
    assert ids.tolist() == [0]
    assert np.allclose(z[0], [10.0, -0.3])


def test_observation_noise_has_the_configured_spread():
    p = Params()
    rng = np.random.default_rng(5)
    pose, lm = np.zeros(3), np.array([[10.0, 0.0]])
    z = np.array([observe(pose, lm, p, rng)[0][0] for _ in range(4000)])
    assert abs(z[:, 0].std() - p.sigma_r) < 0.01 and abs(z[:, 1].std() - p.sigma_b) < 0.002


def test_frames_do_not_depend_on_other_robots():
    sc = builtin("swarm-5")
    import dataclasses
    solo = dataclasses.replace(sc, robots=sc.robots[:1])
    a, b = World(sc, 4), World(solo, 4)
    for _ in range(50):
        fa, fb = a.advance()["r1"], b.advance()["r1"]
        assert np.array_equal(fa.control, fb.control) and np.array_equal(fa.z, fb.z)


def test_robots_in_view_are_measured_from_a_stream_of_their_own():
    """convoy-3's robots see the ones ahead at every observation step (paper-square's never come
    within the sensor's 30 m): range-bearing to the true position, within 4 sigma, and the landmark
    observations stay those a robot alone would make (test above)."""
    import dataclasses

    sc = builtin("convoy-3")
    world, alone = World(sc, 2), World(dataclasses.replace(sc, robots=sc.robots[:1]), 2)
    seen, p = 0, sc.params
    for _ in range(2000):
        frames, solo = world.advance(), alone.advance()
        assert np.array_equal(frames["r1"].z, solo["r1"].z) and not solo["r1"].robots_seen
        for rid, f in frames.items():
            assert f.observed or not f.robots_seen
            for peer, z in zip(f.robots_seen, f.z_robots):
                d = world.poses[peer][:2] - world.poses[rid][:2]
                bearing = np.arctan2(d[1], d[0]) - world.poses[rid][2]
                assert abs(z[0] - np.hypot(*d)) < 4 * p.sigma_r
                assert abs((z[1] - bearing + np.pi) % (2 * np.pi) - np.pi) < 4 * p.sigma_b
                seen += 1
    assert seen == 3 * 2000 // sc.params.observe_every  # r1 sees r2 and r3, r2 sees r3
