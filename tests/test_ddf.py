"""The ddf rule: the robots' own-data marginals added (swarm.core.fusion.ddf, swarm.run.condense)."""
import numpy as np
import pytest
import scipy.linalg

from sim.builtins import load
from sim.scenario import ScenarioError
from swarm.core.faults import Fault, FaultKind, corrupt
from swarm.core.fusion.ddf import combine, ddf
from swarm.core.fusion.fuse import Association
from swarm.core.fusion.types import Condensed, RobotMap, widened
from swarm.core.robot import RobotCore
from swarm.run.condense import FLOOR, SoloSmoother, arrays_to_frames, frames_to_arrays
from swarm.run.optimum import optimum_for_scenario, robot_tracks, scenario_problem
from swarm.run.optimum_graph import SolveOptions
from swarm.run.optimum_solve import batch_map
from swarm.run.setup import check_methods, scenario_core
from swarm.run.simulate import simulate


def random_marginal(rng, ids) -> Condensed:
    """A Gaussian over landmarks ``ids`` with a dense, well-conditioned information matrix."""
    a = rng.normal(size=(2 * len(ids), 2 * len(ids)))
    info = a @ a.T + 2 * len(ids) * np.eye(2 * len(ids))
    return Condensed(np.asarray(ids, np.int64), rng.normal(0, 5, size=(len(ids), 2)), 0.5 * (info + info.T))


def test_combine_is_the_least_squares_solution_of_the_stacked_gaussians():
    rng = np.random.default_rng(3)
    parts = [random_marginal(rng, ids) for ids in ([1, 4, 7], [4, 9], [2, 7, 9, 11])]
    ids, z, share = combine(parts)
    assert ids.tolist() == [1, 2, 4, 7, 9, 11]
    rows, rhs = [], []  # each marginal as whitened residuals U (P x - mu), U^T U = Lambda
    for p in parts:
        u = scipy.linalg.cholesky(p.info)
        place = np.zeros((2 * len(p.ids), 2 * len(ids)))
        for i, j in enumerate(np.searchsorted(ids, p.ids)):
            place[2 * i:2 * i + 2, 2 * j:2 * j + 2] = np.eye(2)
        rows.append(u @ place)
        rhs.append(u @ p.mean.reshape(-1))
    want = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0].reshape(-1, 2)
    np.testing.assert_allclose(z, want, rtol=0, atol=1e-10)
    np.testing.assert_allclose(share.sum(axis=1), 1.0)
    assert share[0].tolist()[1:] == [0.0, 0.0]  # landmark 1: robot 0's alone


def test_one_marginal_comes_back_unchanged_and_maps_without_one_take_no_part():
    rng = np.random.default_rng(4)
    c = random_marginal(rng, [3, 5])
    with_one = RobotMap("a", np.ones(1), c.ids, c.mean[:, None, :] + 9.0, np.zeros((2, 2, 2)), np.zeros(2), c)
    without = RobotMap("b", np.ones(1), c.ids, c.mean[:, None, :] - 9.0, np.zeros((2, 2, 2)), np.zeros(2))
    f = ddf([without, with_one])
    assert f.robots == ("a", "b") and f.weights[:, 0].tolist() == [1.0, 1.0] and not f.weights[:, 1].any()
    np.testing.assert_allclose(f.positions, c.mean, atol=1e-12)


def test_ddf_is_invariant_to_robot_order():
    rng = np.random.default_rng(6)
    maps = [RobotMap(r, np.ones(1), np.array(ids), rng.normal(size=(len(ids), 1, 2)), np.zeros((len(ids), 2, 2)),
                     np.zeros(len(ids)), random_marginal(rng, ids))
            for r, ids in (("a", [1, 2]), ("b", [2, 3]), ("c", [1, 3]))]
    ref = ddf(maps)
    for perm in ([2, 0, 1], [1, 2, 0]):
        out = ddf([maps[i] for i in perm])
        assert out.robots == ref.robots == ("a", "b", "c")
        assert np.array_equal(out.positions, ref.positions) and np.array_equal(out.weights, ref.weights)


def test_the_robots_marginals_add_up_to_the_batch_optimum():
    """paper-square, 3000 steps: each robot's own graph alone, summed, against the centralised batch MAP
    (measured on seeds 1-2: within 1.5-2.2 cm of it, the RMSE to the truth equal to 0.3 mm). The
    bound is the first-order error of linearising each robot's data at its own estimate."""
    sc = load("paper-square", 3000)
    frames, starts, params, motion = scenario_problem(sc, 2)
    joint = batch_map(robot_tracks(frames, starts), params, motion, SolveOptions(marginals=False, odometry_floor=FLOOR))
    parts = []
    for r, fs in frames.items():
        s = SoloSmoother(starts[r], params, motion)
        for f in fs:
            s.add(f)
        parts.append(s.exact())
    ids, z, _ = combine(parts)
    assert np.array_equal(ids, joint.ids)
    assert np.linalg.norm(z - joint.xy, axis=1).max() < 0.1
    truth = np.asarray(sc.landmarks)[ids]
    rmse = lambda xy: np.sqrt(np.mean(np.sum((xy - truth) ** 2, axis=1)))  # noqa: E731
    solo = [np.sqrt(np.mean(np.sum((p.mean - np.asarray(sc.landmarks)[p.ids]) ** 2, axis=1))) for p in parts]
    assert rmse(z) < 1.05 * rmse(joint.xy) and rmse(z) < 0.5 * min(solo)


def test_feedback_does_not_reach_the_marginals():
    """A robot's marginal holds its own data only: folding the fused maps back into the filters changes
    the filters' maps but not one bit of ddf's."""
    sc = load("swarm-5", 1200)
    off = simulate(sc, 1, ["robust", "ddf"])
    ci = simulate(sc, 1, ["robust", "ddf"], feedback="ci")
    assert not np.array_equal(off.final_local["r1"].xy, ci.final_local["r1"].xy)
    for rid, f in off.final_fused["ddf"].items():
        assert np.array_equal(f.positions, ci.final_fused["ddf"][rid].positions)


def test_a_faulty_robot_shifts_its_marginal_too():
    rng = np.random.default_rng(5)
    c = random_marginal(rng, [0, 2])
    m = RobotMap("r3", np.full(2, 0.5), c.ids, rng.normal(size=(2, 2, 2)), np.zeros((2, 2, 2)), np.zeros(2), c)
    bad = corrupt(m, Fault("r3", FaultKind.OFFSET, dx=5.0, dy=-1.0), np.zeros((3, 2)), rng)
    np.testing.assert_allclose(bad.condensed.mean, c.mean + [5.0, -1.0])
    assert bad.condensed.info is c.info


def test_ddf_needs_known_starts_id_association_and_a_condenser():
    with pytest.raises(ScenarioError, match="known starts"):
        check_methods(["mp", "ddf"], known_starts=False)
    with pytest.raises(ScenarioError, match="association id"):
        check_methods(["ddf"], association=Association.NN)
    sc = load("paper-square", 50)
    with pytest.raises(ValueError, match="condenser"):
        RobotCore(scenario_core(sc, 0, 1, ["ddf"]), lambda: sc.landmarks, lambda: 0.0)


def test_a_restored_smoother_makes_the_same_marginal():
    sc = load("paper-square", 1200)
    frames, starts, params, motion = scenario_problem(sc, 1)
    a = SoloSmoother(starts["r1"], params, motion)
    for f in frames["r1"][:600]:
        a.add(f)
    a.latest()
    b = SoloSmoother(starts["r1"], params, motion)
    b.load_state_dict(a.state_dict())
    for f in frames["r1"][600:]:
        a.add(f)
        b.add(f)
    ca, cb = a.exact(), b.exact()
    assert np.array_equal(ca.ids, cb.ids)
    np.testing.assert_allclose(cb.mean, ca.mean, atol=1e-6)
    np.testing.assert_allclose(cb.info, ca.info, rtol=1e-4, atol=1e-6 * np.abs(ca.info).max())


def test_the_kept_frames_come_back_as_they_were():
    sc = load("paper-square", 300)
    frames, _, _, _ = scenario_problem(sc, 1)
    back = arrays_to_frames(frames_to_arrays(frames["r2"], "r2"))
    assert len(back) == len(frames["r2"]) and any(len(f.ids) for f in back)
    for a, b in zip(frames["r2"], back):
        assert (a.robot, a.step, a.t, a.dt, a.observed) == (b.robot, b.step, b.t, b.dt, b.observed)
        assert np.array_equal(a.control, b.control) and np.array_equal(a.z, b.z) and np.array_equal(a.ids, b.ids)


def test_a_marginal_gtsam_refuses_keeps_the_last_one(monkeypatch):
    sc = load("paper-square", 400)
    frames, starts, params, motion = scenario_problem(sc, 1)
    s = SoloSmoother(starts["r1"], params, motion)
    for f in frames["r1"][:200]:
        s.add(f)
    first = s.exact()
    import gtsam

    def refuse(*_):
        raise RuntimeError("Indeterminate linear system detected")

    monkeypatch.setattr(gtsam, "Marginals", refuse)
    for f in frames["r1"][200:]:
        s.add(f)
    assert s.exact() is first and s.failures == 1


def test_with_trust_a_faulty_robot_does_not_move_ddf():
    """byzantine-5 (r3 publishes its map and marginal shifted 5 m), 2400 steps: without trust ddf
    follows it (1.69 m); with it, ddf fuses the trusted robots' marginals only and stays within 1.5x
    of the honest robots' batch optimum on the same landmarks (measured 0.064 against 0.064 m; at
    1200 steps r4 still held its peers suspect and fused its own marginal alone, 0.23 m)."""
    sc = load("byzantine-5", 2400)
    trusting = simulate(sc, 1, ["robust", "ddf"])
    blind = simulate(sc, 1, ["robust", "ddf"], trust=False)
    honest = optimum_for_scenario(sc, 1)["optimum"]
    truth = np.asarray(sc.landmarks)
    rmse = lambda ids, xy: np.sqrt(np.mean(np.sum((xy - truth[ids]) ** 2, axis=1)))  # noqa: E731
    for rid in ("r1", "r2", "r4", "r5"):
        f, g = trusting.final_fused["ddf"][rid], blind.final_fused["ddf"][rid]
        r3 = f.robots.index("r3")
        assert f.robots == g.robots and not f.weights[:, r3].any() and g.weights[:, r3].any()
        floor = rmse(f.ids, honest.xy[np.searchsorted(honest.ids, f.ids)])  # the optimum on the same landmarks
        assert rmse(f.ids, f.positions) < 1.5 * floor < rmse(g.ids, g.positions)


def test_widened_names_every_robot_with_weight_0_for_the_ones_left_out():
    rng = np.random.default_rng(7)
    f = ddf([RobotMap("b", np.ones(1), np.array([1]), rng.normal(size=(1, 1, 2)), np.zeros((1, 2, 2)),
                      np.zeros(1), random_marginal(rng, [1]))])
    w = widened(f, ("a", "b", "c"))
    assert w.robots == ("a", "b", "c") and w.weights.tolist() == [[0.0, 1.0, 0.0]]
    assert w.positions is f.positions and w.ids is f.ids
