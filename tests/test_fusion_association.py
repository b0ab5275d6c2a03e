"""Cross-robot landmark association: by id, and gated nearest neighbour (optimal assignment)."""
from __future__ import annotations

import numpy as np
import pytest

from swarm.core.fusion.association import (Association, associate, association_scores, gate_threshold,
                                           mahalanobis2)
from swarm.core.fusion.rules import RULES
from swarm.core.fusion.types import RobotMap, local_estimates

GRID = np.stack(np.meshgrid(np.arange(6) * 10.0, np.arange(5) * 10.0), -1).reshape(-1, 2)


def robot_map(rng, robot, offset=None, drift=(0.3, 1.0), noise=0.1, seen=0.7, n=50):
    """A robot seeing a random subset of the 10 m grid; estimates = truth + a robot-wide
    drift (random direction, magnitude in ``drift``) + noise; overconfident covariances."""
    ids = np.flatnonzero(rng.random(len(GRID)) < seen)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    shift = rng.uniform(*drift) * np.array([np.cos(angle), np.sin(angle)])
    if offset is not None:
        shift = np.asarray(offset, dtype=float)
    centres = GRID[ids] + shift + rng.normal(0.0, noise, (ids.size, 2))
    positions = centres[:, None, :] + 0.1 * rng.normal(size=(ids.size, n, 2))
    return RobotMap(robot, np.full(n, 1.0 / n), ids, positions.astype(np.float32),
                    np.tile(0.002 * np.eye(2), (ids.size, 1, 1)), np.zeros(ids.size, np.int64))


def test_id_mode_returns_the_maps_unchanged():
    rng = np.random.default_rng(50)
    maps = [robot_map(rng, f"r{c}") for c in range(3)]
    out, labels = associate(maps, mode=Association.ID)
    assert all(a is b for a, b in zip(out, maps))
    assert labels == {(m.robot, int(i)): int(i) for m in maps for i in m.ids}
    scores = association_scores(labels)
    assert scores["precision"] == scores["recall"] == 1.0
    assert scores["pairs_true"] == scores["pairs_predicted"] > 0


@pytest.mark.parametrize("seed", [51, 52, 53])
def test_nn_recovers_the_association_on_a_drifting_grid(seed):
    rng = np.random.default_rng(seed)
    maps = [robot_map(rng, f"robot{c}") for c in range(4)]
    out, labels = associate(maps, mode=Association.NN)
    scores = association_scores(labels)
    assert scores["pairs_true"] > 50
    assert scores["precision"] >= 0.95 and scores["recall"] >= 0.95


def test_relabelled_maps_are_consistent_and_one_to_one():
    rng = np.random.default_rng(54)
    maps = [robot_map(rng, f"r{c}") for c in range(3)]
    out, labels = associate(maps, mode="nn")
    for m, o in zip(maps, out):
        assert o.robot == m.robot and np.all(np.diff(o.ids) > 0)  # sorted, one-to-one
        z_in, z_out = local_estimates(m), local_estimates(o)
        for k, lid in enumerate(m.ids):
            row = np.searchsorted(o.ids, labels[(m.robot, int(lid))])
            np.testing.assert_allclose(z_out[row], z_in[k])
    fused = RULES["mean"](out)  # the fusion rules now associate by label
    assert fused.ids.size == len(set(labels.values()))


def test_gate_rejects_a_robot_with_a_20m_offset():
    rng = np.random.default_rng(55)
    maps = [robot_map(rng, f"r{c}") for c in range(3)]
    # 20 m at an angle that lands mid-cell (~6 m from any grid landmark)
    far = robot_map(rng, "r9", offset=20.0 * np.array([0.75, np.sqrt(1 - 0.75 ** 2)]))
    _, labels = associate(maps + [far], mode="nn")
    far_labels = {lab for (robot, _), lab in labels.items() if robot == "r9"}
    other_labels = {lab for (robot, _), lab in labels.items() if robot != "r9"}
    assert far_labels and not far_labels & other_labels
    scores = association_scores(labels)
    assert scores["precision"] >= 0.95 and scores["recall"] < 0.8  # r9's true pairs are lost


def test_scores_on_a_hand_made_example():
    labels = {("a", 1): 0, ("b", 1): 0, ("c", 1): 0,  # right
              ("a", 2): 1, ("b", 3): 1,               # wrong pair
              ("b", 2): 2}                            # missed: (a,2)-(b,2)
    scores = association_scores(labels)
    assert scores == {"precision": 0.75, "recall": 0.75, "pairs_true": 4, "pairs_predicted": 4,
                      "true_positive": 3}
    assert association_scores(labels, truth=lambda r, i: i)["precision"] == 0.75


def test_mahalanobis_and_gate():
    rng = np.random.default_rng(56)
    z, mu = rng.normal(size=(4, 2)), rng.normal(size=(3, 2))
    a = rng.normal(size=(4, 2, 2))
    s = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(2)
    c = np.tile(np.diag([0.5, 2.0]), (3, 1, 1))
    m2 = mahalanobis2(z, s, mu, c)
    for i in range(4):
        for k in range(3):
            d = z[i] - mu[k]
            assert m2[i, k] == pytest.approx(d @ np.linalg.solve(s[i] + c[k], d))
    from scipy.special import gammainc  # chi-square CDF with k dof: P(k / 2, x / 2)
    for p in (0.9, 0.99, 0.999):
        assert gammainc(1.0, gate_threshold(p) / 2.0) == pytest.approx(p)


def test_unknown_mode_raises():
    with pytest.raises(ValueError):
        associate([], mode="magic")


def test_mode_values_mean_the_enum():
    """The command line's strings name the same modes as the enum (``Association("nn")``)."""
    rng = np.random.default_rng(55)
    maps = [robot_map(rng, f"r{c}") for c in range(3)]
    assert associate(maps, mode="nn")[1] == associate(maps, mode=Association.NN)[1]
    assert associate(maps)[1] == associate(maps, mode="id")[1]
    assert associate(maps)[1] != associate(maps, mode=Association.NN)[1]
