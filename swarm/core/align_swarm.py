"""One robot's alignment of the swarm's frames (unknown starts): which pairs, how often, what is fused.

``SwarmAlignment`` sits in a ``swarm.core.robot.RobotCore`` whose robots start at the origins
of their own frames. At every fusion round it takes the maps the robot holds (its own and
the peers' newest) and:

1. aligns **every pair** of them (robot a < robot b by name: one ``PairAligner`` of T_ab
   each), not only itself with each peer, so a peer that shares no landmark with us is
   still reached through a third robot and the cycles a-b, b-c, c-a can be checked;
2. searches a pair's transform every round until it is accepted, then only every
   ``recheck_every`` rounds (``AlignConfig``; the accepted transform is kept in between);
   a pair is not searched while either map (by ids: the shared ids) has fewer landmarks
   than the test's ``min_inliers``;
3. chains the accepted transforms (``swarm.core.frame_graph.swarm_frames``: anchor = the
   lowest robot name, maximum spanning tree by inliers) and gives each peer connected to
   us its T_(me, peer); when a cycle does not close, only peers with a direct accepted
   transform to us are given one (theirs), so one wrong edge cannot carry a peer's map.

Transforms are computed by each robot from the maps it holds, never published: the same
core runs in ``cslam simulate`` and in a robot process. A round's search is a pure function
of the two maps (its rng is seeded by the run seed, the pair's names and the maps' steps,
``pair_rng``), so cores of one process holding equal maps share it (the memo) and a robot
process computes the same one; the acceptance state (``PairAligner``) is each robot's own.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from swarm.core.align import AlignParams, MapPoints, RoundAlignment, align_round, map_points
from swarm.core.align_accept import AcceptParams, PairAligner
from swarm.core.frame_graph import FrameEdge, Rigid2, swarm_frames
from swarm.core.fusion.types import RobotMap

Pair = tuple[str, str]  # (a, b), a < b: the aligner of T_ab (b's frame into a's)


@dataclass(frozen=True)
class AlignConfig:
    """How a robot aligns. by_id : associate by landmark ids; recheck_every : rounds between
    searches of an accepted transform (1: every round); params / accept : the search's and the test's."""

    by_id: bool = True
    recheck_every: int = 5
    params: AlignParams = field(default_factory=AlignParams)
    accept: AcceptParams = field(default_factory=AcceptParams)


# With ids a match cannot be wrong by chance, so the 8 inliers that guard nn association against
# fits of a symmetric layout (docs/alignment.md) only delay a pair, and so does the 5 m baseline of
# a seed pair (a short one only makes a noisier seed for the weighted fit): on MRCLAM run 6 (a
# 3 x 9 m arena) a pair's first 8 shared landmarks come 79-209 s after its first 2, and early maps
# hold no pair 5 m apart. 4 pairs leave 5 dof to the residual test.
ID_MIN_INLIERS = 4
ID_MIN_BASELINE = 1.0  # [m]
# Feedback changes a filter for good, where a fused map is made anew every round: it waits until
# every edge of the chain to each fused peer holds this many inliers (nn's acceptance count). On
# MRCLAM run 6 with ci, feeding back through the 4-inlier transforms raised the fused maps from
# 0.91 to 1.23 m (seeds 1-10, docs/alignment.md).
FEEDBACK_MIN_INLIERS = 8


def align_config(by_id: bool, recheck_every: int = 5) -> AlignConfig:
    """A robot's AlignConfig: by ids, seed pairs from ``ID_MIN_BASELINE`` m and acceptance from
    ``ID_MIN_INLIERS`` shared landmarks; else (nn) the defaults."""
    if not by_id:
        return AlignConfig(False, recheck_every)
    return AlignConfig(True, recheck_every, AlignParams(min_baseline=ID_MIN_BASELINE),
                       AcceptParams(min_inliers=ID_MIN_INLIERS))


def chain_support(me: str, tree) -> dict[str, int]:
    """peer -> the fewest inliers (edge weight) on the tree path from ``me`` to it (tree : FrameEdges)."""
    nbrs: dict[str, list[tuple[str, int]]] = {}
    for e in tree:
        nbrs.setdefault(e.a, []).append((e.b, int(e.weight)))
        nbrs.setdefault(e.b, []).append((e.a, int(e.weight)))
    support, todo = {me: 1 << 30}, [me]
    while todo:
        a = todo.pop()
        for b, w in nbrs.get(a, []):
            if b not in support:
                support[b] = min(support[a], w)
                todo.append(b)
    support.pop(me)
    return support


def pair_rng(seed: int, a: str, b: str, step_a: int, step_b: int) -> np.random.Generator:
    """RANSAC's stream for pair (a, b) on the maps of steps (step_a, step_b): a pure function of them."""
    return np.random.default_rng([seed, 3, zlib.crc32(a.encode()), zlib.crc32(b.encode()), step_a, step_b])


def robot_start_transform(start: np.ndarray) -> Rigid2:
    """T(start) (3,) [m, m, rad]: a robot's local frame (its filter's origin) into the world's,
    x_world = R(phi) x_local + (x, y)."""
    return Rigid2(float(start[2]), float(start[0]), float(start[1]))


class SwarmAlignment:
    """Robot ``me``'s aligners of every pair it holds (module doc); ``events`` : every acceptance
    and switch (step, pair, transform (3,), centre (2,)) in order, for the metrics."""

    def __init__(self, me: str, seed: int, cfg: AlignConfig = AlignConfig()) -> None:
        self.me, self.seed, self.cfg = me, seed, cfg
        self.aligners: dict[Pair, PairAligner] = {}
        self.searched: dict[Pair, int] = {}  # pair -> round of its last search
        self.rounds = 0
        self.cycle_failures = 0  # rounds whose frames had a cycle that did not close
        self.events: list[dict] = []
        self.matched: dict[Pair, list[list[int]]] = {}  # pair -> (id in a, id in b) of the accepted fit's inliers
        self.support: dict[str, int] = {}  # peer -> fewest inliers of an edge of its chain, this round

    def _aligner(self, pair: Pair) -> PairAligner:
        if pair not in self.aligners:  # its own rng is never drawn from: searches use pair_rng
            self.aligners[pair] = PairAligner(np.random.default_rng(0), self.cfg.params, self.cfg.by_id,
                                              self.cfg.accept)
        return self.aligners[pair]

    def _due(self, pair: Pair, a: MapPoints, b: MapPoints) -> bool:
        """Search ``pair`` this round? Not before both maps can pass; accepted: every recheck_every rounds."""
        need = self.cfg.accept.min_inliers
        if self.cfg.by_id:
            if np.intersect1d(a.ids, b.ids).size < need:
                return False
        elif min(len(a.ids), len(b.ids)) < need:
            return False
        acc = self.aligners.get(pair)
        return acc is None or acc.accepted is None or self.rounds - self.searched[pair] >= self.cfg.recheck_every

    def update(self, maps: Mapping[str, tuple[int, RobotMap]], step: int, memo: dict | None = None
               ) -> dict[str, Rigid2]:
        """One fusion round. maps : robot -> (step of its map, map), ours included. Returns
        peer -> T_(me, peer) (the peer's frame into ours) for the peers we may fuse."""
        self.rounds += 1
        robots = sorted(maps)
        pts = {r: map_points(maps[r][1], self.cfg.params.sigma_floor) for r in robots}
        for i, a in enumerate(robots):
            for b in robots[i + 1:]:
                if self._due((a, b), pts[a], pts[b]):
                    self._search((a, b), pts, maps, step, memo)
        return self._frames(robots, pts)

    def _search(self, pair: Pair, pts: Mapping[str, MapPoints], maps: Mapping, step: int, memo: dict | None) -> None:
        a, b = pair
        key = ("align", a, maps[a][0], b, maps[b][0])
        r: RoundAlignment | None = memo.get(key) if memo is not None else None
        if r is None:
            r = align_round(pts[a], pts[b], self.cfg.params, pair_rng(self.seed, a, b, maps[a][0], maps[b][0]),
                            self.cfg.by_id)
            if memo is not None:
                memo[key] = r
        aligner = self._aligner(pair)
        before = (aligner.accepted_step, aligner.switches)
        state = aligner.judge(r, step)
        self.searched[pair] = self.rounds
        if state.accepted is not None and state.accepted is r.best:  # accepted, refreshed or switched
            f = r.best
            inl = f.pairs[f.d2 <= self.cfg.params.gate_d2]
            self.matched[pair] = np.stack((pts[a].ids[inl[:, 0]], pts[b].ids[inl[:, 1]]), axis=1).tolist()
        if (state.accepted_step, state.switches) != before:
            self.events.append({"step": int(step), "a": a, "b": b, "transform": state.transform.as_array().tolist(),
                                "centre": state.accepted.centre.tolist(), "switch": state.switches > before[1],
                                "matched_ids": self.matched[pair]})

    def _frames(self, robots: list[str], pts: Mapping[str, MapPoints]) -> dict[str, Rigid2]:
        """peer -> T_(me, peer) through the accepted transforms (module doc, 3)."""
        edges = [FrameEdge(a, b, al.accepted.transform, float(al.accepted.inliers))
                 for (a, b), al in sorted(self.aligners.items())
                 if a in pts and b in pts and al.accepted is not None]
        if not edges:
            self.support = {}
            return {}
        centres = {r: p.xy.mean(axis=0) if len(p.ids) else np.zeros(2) for r, p in pts.items()}
        frames = swarm_frames(robots, edges, centres, self.cfg.params.distinct_m, self.cfg.params.distinct_deg)
        if frames.consistent:
            out = {p: frames.transform(p, self.me) for p in robots if p != self.me}
            self.support = chain_support(self.me, frames.tree)
            return {p: t for p, t in out.items() if t is not None}
        self.cycle_failures += 1
        direct = {}
        for e in edges:
            if e.a == self.me:
                direct[e.b] = e.transform  # T_(me, b)
            elif e.b == self.me:
                direct[e.a] = e.transform.inverse()  # T_(me, a) = T_(a, me)^-1
        self.support = {e.b if e.a == self.me else e.a: int(e.weight) for e in edges if self.me in (e.a, e.b)}
        return direct

    def sure(self, peers) -> bool:
        """True when the chain to every one of ``peers`` held ``FEEDBACK_MIN_INLIERS`` inliers per edge
        at the last round (the feedback's test)."""
        return all(self.support.get(p, 0) >= FEEDBACK_MIN_INLIERS for p in peers)

    def report(self) -> dict:
        """Plain data for the metrics: per pair "a->b" (a < b) the accepted T_ab (3,) or None, its
        first accepted step, its matched centre (2,) in b's frame, rejected rounds, switches, the
        landmark ids (id in a, id in b) its inliers matched; events; rounds; cycle_failures."""
        pairs = {}
        for (a, b), al in sorted(self.aligners.items()):
            acc = al.accepted
            pairs[f"{a}->{b}"] = {"transform": acc.transform.as_array().tolist() if acc is not None else None,
                                  "centre": acc.centre.tolist() if acc is not None else None,
                                  "accepted_step": al.accepted_step, "rejected": int(sum(al.rejected.values())),
                                  "rejected_by": dict(al.rejected), "switches": al.switches,
                                  "matched_ids": self.matched.get((a, b), [])}
        return {"pairs": pairs, "events": [dict(e) for e in self.events], "rounds": self.rounds,
                "cycle_failures": self.cycle_failures}

    def state_dict(self) -> dict:
        """Plain-data checkpoint: every pair's aligner, when it was searched, the counters, the events."""
        return {"aligners": {f"{a}\n{b}": al.state_dict() for (a, b), al in self.aligners.items()},
                "searched": {f"{a}\n{b}": k for (a, b), k in self.searched.items()}, "rounds": self.rounds,
                "cycle_failures": self.cycle_failures, "events": [dict(e) for e in self.events],
                "matched": {f"{a}\n{b}": v for (a, b), v in self.matched.items()}}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        self.aligners, self.searched = {}, {}
        for key, s in d["aligners"].items():
            a, b = key.split("\n")
            self._aligner((a, b)).load_state_dict(s)
        self.searched = {tuple(k.split("\n")): int(v) for k, v in d["searched"].items()}
        self.rounds, self.cycle_failures = int(d["rounds"]), int(d["cycle_failures"])
        self.events = [dict(e) for e in d["events"]]
        self.matched = {tuple(k.split("\n")): [list(p) for p in v] for k, v in d.get("matched", {}).items()}
