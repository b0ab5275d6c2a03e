"""Aligning by ids accepts a pair from 4 shared landmarks; nn keeps its 8 (chance fits of symmetric layouts)."""
from __future__ import annotations

import numpy as np

from swarm.core.align_swarm import ID_MIN_INLIERS, SwarmAlignment, align_config
from swarm.core.frame_graph import Rigid2
from swarm.core.fusion.types import RobotMap

SEED = 5
T_AB = Rigid2(0.6, 3.0, -2.0)  # robot b's frame into robot a's


def robot_map(name: str, ids: np.ndarray, xy: np.ndarray) -> RobotMap:
    """A map of 4 identical particles per landmark at xy (L, 2) [m], covariance 0.05^2 I."""
    parts = np.repeat(xy[:, None, :], 4, axis=1).astype(np.float32)
    return RobotMap(name, np.full(4, 0.25), ids, parts, np.tile(np.eye(2) * 0.05 ** 2, (len(ids), 1, 1)),
                    np.zeros(len(ids), dtype=np.int64))


SPREAD = np.array([[0.0, 0.0], [9.0, 1.0], [4.0, 8.0], [12.0, 10.0], [-3.0, 11.0], [7.0, -6.0], [15.0, 3.0]])
ARENA = SPREAD / 4.0  # the same layout in a 4.5 x 4.25 m arena (MRCLAM's is 3 x 9 m): no pair 5 m apart


def maps(shared: int, truth: np.ndarray = SPREAD, noise: float = 0.1) -> dict[str, tuple[int, RobotMap]]:
    """a and b share ``shared`` landmarks (ids 0..shared-1) of ``truth`` (K, 2) [m], b's in its own
    frame, N(0, noise^2) [m] per axis."""
    rng = np.random.default_rng(SEED)
    ids = np.arange(shared)
    xy_a = truth[:shared] + rng.normal(0.0, noise, (shared, 2))
    xy_b = T_AB.inverse().apply(truth[:shared] + rng.normal(0.0, noise, (shared, 2)))
    return {"a": (1, robot_map("a", ids, xy_a)), "b": (1, robot_map("b", ids, xy_b))}


def rounds(cfg, m: dict, n: int = 4) -> dict:
    """n fusion rounds of robot a on the same maps; the last round's peer -> T_(a, peer)."""
    al = SwarmAlignment("a", SEED, cfg)
    for k in range(n):
        out = al.update(m, 40 * (k + 1))
    return out


def test_a_pair_with_four_shared_ids_is_accepted_by_ids_and_right():
    assert align_config(True).accept.min_inliers == ID_MIN_INLIERS == 4
    assert align_config(False).accept.min_inliers == 8
    got = rounds(align_config(True), maps(5))["b"]
    assert abs(got.theta - T_AB.theta) < np.radians(2.0) and np.hypot(got.tx - T_AB.tx, got.ty - T_AB.ty) < 0.5


def test_the_nn_threshold_would_wait_and_three_ids_are_not_enough():
    from swarm.core.align_swarm import AlignConfig

    assert "b" not in rounds(AlignConfig(True), maps(5))  # 8 inliers needed: not searched yet
    assert "b" not in rounds(align_config(True), maps(3))


def test_a_small_arena_is_aligned_by_ids_where_a_5_m_seed_baseline_finds_no_pair():
    from swarm.core.align_accept import AcceptParams
    from swarm.core.align_swarm import AlignConfig

    small = maps(5, ARENA, noise=0.03)
    assert "b" not in rounds(AlignConfig(True, accept=AcceptParams(min_inliers=ID_MIN_INLIERS)), small)
    got = rounds(align_config(True), small)["b"]
    assert abs(got.theta - T_AB.theta) < np.radians(2.0) and np.hypot(got.tx - T_AB.tx, got.ty - T_AB.ty) < 0.3


def test_feedback_waits_for_chains_of_eight_inliers():
    from swarm.core.align_swarm import FEEDBACK_MIN_INLIERS, chain_support
    from swarm.core.frame_graph import FrameEdge

    tree = [FrameEdge("a", "b", T_AB, 12.0), FrameEdge("b", "c", T_AB, 5.0), FrameEdge("d", "a", T_AB, 9.0)]
    assert chain_support("a", tree) == {"b": 12, "c": 5, "d": 9}  # the weakest edge on the way
    assert chain_support("c", tree) == {"b": 5, "a": 5, "d": 5}
    al = SwarmAlignment("a", SEED, align_config(True))
    fused = ["b" in al.update(maps(5), 40 * (k + 1)) for k in range(4)]
    assert fused == [False, False, True, True]  # accepted at the third agreeing round, fused from then on
    assert al.support == {"b": 5} and not al.sure(["b"]) and al.sure([])
    big = {r: (1, robot_map(r, np.arange(12), xy)) for r, xy in
           (("a", np.c_[np.arange(12.0) * 3, np.arange(12.0) ** 1.5]),
            ("b", T_AB.inverse().apply(np.c_[np.arange(12.0) * 3, np.arange(12.0) ** 1.5])))}
    for k in range(4):
        al.update(big, 200 + 40 * k)
    assert al.support["b"] >= FEEDBACK_MIN_INLIERS and al.sure(["b"])
