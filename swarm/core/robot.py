"""One robot's loop, written once: its filter, its round schedule, its peers' maps, its fusion.

``RobotCore`` is deterministic and does no I/O. It takes a frame (``on_frame``), a peer's
map (``on_peer_map``), a peer's liveliness (``on_peer_alive``) and a fusion round
(``fuse``), and returns what to send: ``MapOut`` (the summary to publish, faulted if the
scenario says so) and ``FuseDue`` (a round to fuse). Two drivers run it:
``swarm.run.delivery`` (N cores and the world in one process, delivery in a fixed order:
``cslam simulate``) and ``swarm.node.robot`` (one core per process, over Zenoh). In
lockstep both hand every core the same inputs in the same order, so the maps are equal
bit for bit.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Mapping

import numpy as np

from swarm.core.align_swarm import SwarmAlignment, align_config
from swarm.core.faults import FaultKind, active_fault, corrupt
from swarm.core.feedback import Feedback, ci_shift
from swarm.core.filter import FastSLAM2
from swarm.core.frame_graph import reexpress_map
from swarm.core.drift import DriftTrack
from swarm.core.frames import Frame
from swarm.core.fusion.ddf import Condenser
from swarm.core.fusion.evidence import pair_medians
from swarm.core.fusion.fuse import TRUST_RULES, Association, Prepared, fuse_prepared, prepare
from swarm.core.fusion.trust import PeerTrust, is_trusted, trust_change
from swarm.core.fusion.types import FusedMap, RobotMap
from swarm.core.peers import PeerMaps, Stamped
from swarm.core.record import Recorder
from swarm.core.robot_sightings import RobotSightings
from swarm.core.smoothing import corrected_poses, smooth_shift
from swarm.core.robot_types import CoreConfig, FuseDue, Fused, MapOut, Motion, fault_rng, filter_rng

__all__ = ["CoreConfig", "FuseDue", "Fused", "MapOut", "Memo", "Motion", "Output", "RobotCore", "fault_rng",
           "filter_rng"]


Output = MapOut | FuseDue
Memo = dict  # (robot, step) inputs -> Fused maps: robots holding equal inputs share one fusion


class RobotCore:
    """One robot (see the module docstring). ``truth()`` gives the true landmarks (M, 2) a noise
    fault needs; ``clock()`` the time [s] for the lost-peer TTL; ``condenser`` the robot's own-data
    smoother, which the ``ddf`` rule needs (``swarm.run.setup.condenser_for``; None without ddf)."""

    def __init__(self, cfg: CoreConfig, truth: Callable[[], np.ndarray], clock: Callable[[], float],
                 condenser: Condenser | None = None) -> None:
        if "ddf" in cfg.methods and condenser is None:
            raise ValueError("the ddf rule needs the robot's condenser (swarm.run.setup.condenser_for)")
        self.cfg, self.truth, self.condenser = cfg, truth, condenser
        motion = cfg.motion_model()
        self.filter = FastSLAM2(cfg.params, cfg.start, filter_rng(cfg.seed, cfg.index), motion=motion,
                                capacity=cfg.capacity)
        self.recorder = Recorder(cfg.robot, cfg.schedule.frames, cfg.start, cfg.methods if cfg.fusing else ())
        self.recorder.last_fusion_step = cfg.schedule.last_round
        self.peers = PeerMaps(cfg.robot, cfg.peer_ttl_s, clock)
        self.frames = 0  # frames applied
        self.association_scores: list[dict] = []
        self.feedback_shift_m = 0.0  # RMS shift of the last feedback [m]
        self.drift = DriftTrack(cfg.schedule.frames, np.zeros((3, 3)), cfg.start, motion, cfg.params.Q) if (
            cfg.feedback is Feedback.SMOOTH and cfg.fusing) else None  # the start is exact in its frame
        self.trust = PeerTrust(cfg.robot, cfg.trust) if cfg.uses_trust else None
        self.alignment = None if cfg.known_starts or not cfg.fusing else SwarmAlignment(
            cfg.robot, cfg.seed, align_config(cfg.association is Association.ID, cfg.align_recheck_every))
        self.sightings = RobotSightings(cfg.sightings, cfg.fusing) if (
            cfg.sightings is not None and cfg.n_robots > 1) else None
        self.last_t = 0.0  # time [s] of the last frame

    @property
    def rounds_change_filter(self) -> bool:
        """A fusion round writes the filter (feedback, robot sightings): a driver must not step it meanwhile."""
        weighs = self.sightings is not None and self.sightings.waiting is not None
        return self.cfg.feedback_method is not None or weighs

    def begin(self) -> list[Output]:
        """The rounds before the robot's first frame (datasets)."""
        if self.cfg.schedule.frames == 0:
            self._finish()
        return self._rounds(0, 0.0)

    def on_frame(self, frame: Frame) -> list[Output]:
        """Apply the next frame (steps in order) and return what it makes the robot send."""
        self.filter.step(frame)
        if self.condenser is not None:
            self.condenser.add(frame)
        self.frames += 1
        n = self.frames
        pose = self.filter.pose_estimate()
        self.recorder.pose(n, pose)
        self.last_t = float(frame.t)
        if self.sightings is not None:
            self.sightings.on_frame(self.filter, frame, pose)
        if self.drift is not None:
            self.drift.advance(frame, pose)
        out = self._rounds(n, frame.t)
        if not out and self.cfg.schedule.publishes_after(n):
            out.append(self._map_out(n, frame.t, self._summary(None), False))
        if n == self.cfg.schedule.frames:
            self._finish()
        return out

    def _finish(self) -> None:
        if not self.cfg.schedule.periodic_rounds:  # datasets: the final map is after every frame
            self.recorder.final_map(self.filter.local_map())
        self.recorder.duplicates_dropped = self.filter.duplicates_dropped
        self.recorder.filter_done = True

    def _rounds(self, n: int, t: float) -> list[Output]:
        """Publish, record and (if fusing) fuse at every round that follows frame ``n``."""
        out: list[Output] = []
        for step in self.cfg.schedule.rounds_after(n):
            own = self._summary(step)
            out.append(self._map_out(step, t, own, True))
            self.recorder.local_map(step, self.filter.local_map())
            if self.cfg.fusing:
                out.append(FuseDue(step, own))
        return out

    def _summary(self, round_step: int | None) -> RobotMap:
        """The filter's summary, with the condenser's marginal when fusing with ddf: brought up to
        date at the run's last round, else as ``Condenser.latest`` gives it (``round_step`` None:
        a summary between rounds, with the marginal already made)."""
        own = self.filter.summary(self.cfg.robot)
        if self.sightings is not None and round_step is not None:
            own = dataclasses.replace(own, track=self.sightings.track.take())
        if self.condenser is None:
            return own
        c = self.condenser
        made = c.last if round_step is None else c.exact() if round_step == self.cfg.schedule.last_round else c.latest()
        return dataclasses.replace(own, condensed=made)

    def _map_out(self, step: int, t: float, own: RobotMap, at_round: bool) -> MapOut:
        """The summary of ``step`` as published: corrupted by the fault in force, if any."""
        cfg, m = self.cfg, own
        fault = active_fault(cfg.faults, cfg.robot, step)
        if fault is not None and len(m.ids):
            truth = self.truth() if fault.kind is FaultKind.NOISE else np.zeros((0, 2))
            m = corrupt(m, fault, truth, fault_rng(cfg.seed, cfg.index, step))
        return MapOut(step, float(t), self.filter.pose_estimate(), m, at_round)

    def on_peer_map(self, robot: str, step: int, m: RobotMap) -> None:
        """Keep a peer's (admitted) summary of ``step`` and, first, its track for our sightings: a robot
        process's fusion thread may fuse the round as soon as the summary is in ``peers``."""
        if self.sightings is not None:
            self.sightings.on_peer_track(robot, m.track)
        self.peers.put(robot, step, m)

    def on_peer_alive(self, robot: str, alive: bool) -> None:
        """A peer's liveliness changed (a lost peer's map is fused ``peer_ttl_s`` longer)."""
        self.peers.set_alive(robot, alive)

    def fuse(self, due: FuseDue, memo: Memo | None = None) -> Fused:
        """Fuse our summary with the peers' newest ones of a step <= ``due.step`` and record it.

        memo : shared between cores of one process; equal inputs are prepared and fused by the
        paper's rules once. The rules that take trust run per robot, after its trust update.
        """
        inputs, frames = self.peers.at(due.step), ()
        if self.alignment is not None:  # unknown starts: only the aligned peers, in our frame
            inputs, frames = self._aligned(due, inputs, memo)
        key = tuple(sorted([(self.cfg.robot, due.step)] + [(r, m.step) for r, m in inputs.items()])) + frames
        cached = memo.get(key) if memo is not None else None
        if cached is None:
            prep = prepare(due.own, {r: m.map for r, m in inputs.items()}, self.cfg.association)
            plain = [m for m in self.cfg.methods if self.trust is None or m not in TRUST_RULES]
            cached = (prep, fuse_prepared(prep, plain, self.cfg.fusion))
            if prep.scores is not None:
                self.association_scores.append(prep.scores)
            if memo is not None:
                memo[key] = cached
        prep, maps = cached
        if self.trust is not None:
            maps = {**maps, **self._fuse_trusted(due, prep)}
        fused = Fused(due.step, {m: maps[m] for m in self.cfg.methods}, tuple(sorted(inputs)))
        self._record(due, inputs, fused)
        self._fold_back(due, inputs, fused)
        if self.sightings is not None:
            self.sightings.weigh(self.filter, self.last_t, {} if self.trust is None else self.trust.states)
        return fused

    def _aligned(self, due: FuseDue, inputs: Mapping[str, Stamped], memo: Memo | None
                 ) -> tuple[dict[str, Stamped], tuple]:
        """Unknown starts: the peers' maps with an accepted chain of transforms, re-expressed in our
        frame (x_me = T_(me, peer) x_peer), and the memo key part naming our frame and the transforms."""
        held = {r: (m.step, m.map) for r, m in inputs.items()} | {self.cfg.robot: (due.step, due.own)}
        to_me = self.alignment.update(held, due.step, memo)
        out = {r: Stamped(m.step, reexpress_map(m.map, to_me[r])) for r, m in inputs.items() if r in to_me}
        return out, (("frame", self.cfg.robot, tuple((r, tuple(to_me[r].as_array())) for r in sorted(out))),)

    def _fuse_trusted(self, due: FuseDue, prep: Prepared) -> dict[str, FusedMap]:
        """Update our peer trust from the round's maps, then fuse with the rules that take it."""
        own, peers = prep.split(self.cfg.robot)
        evidence, tp = None, self.trust.params  # without our map in the round, our empty map joins the vote
        if own is not None:
            evidence = prep.once(("pair_medians", tp), lambda: pair_medians(prep.maps, tp, prep.stack(False)))
        for ev in self.trust.update(own if own is not None else due.own, peers, due.step, evidence):
            self.recorder.trust_event(trust_change(ev))
        states = self.trust.states
        if own is None and not any(is_trusted(r, states) for r in peers):
            prep = Prepared([due.own], None, None)  # only untrusted peers have landmarks: ours (none) alone
        return fuse_prepared(prep, [m for m in self.cfg.methods if m in TRUST_RULES], self.cfg.fusion, states)

    def _fold_back(self, due: FuseDue, inputs: Mapping, fused: Fused) -> None:
        """``--feedback``: shift our landmarks toward the fused map (``swarm.core.feedback``)."""
        method = self.cfg.feedback_method
        if method is None or method not in fused.maps:
            return
        if self.alignment is not None and not self.alignment.sure(inputs):
            return  # unknown starts: not through a transform short of FEEDBACK_MIN_INLIERS
        maps = {r: m.map for r, m in inputs.items()} | {self.cfg.robot: due.own}
        g_now = None
        if self.drift is not None:
            ids, shift, g_now = smooth_shift(due.own, maps, fused.maps[method], self.cfg.fusion, self.drift)
        else:
            ids, shift = ci_shift(due.own, maps, fused.maps[method], self.cfg.fusion)
        if len(ids):
            s = self.filter.state
            lm = s.lm_mean.copy()
            lm[:, ids] += shift[None]  # the same shift for every particle's estimate of the landmark
            pose = s.pose if g_now is None else corrected_poses(s.pose, g_now)
            self.filter.state = dataclasses.replace(s, lm_mean=lm, pose=pose)
            self.feedback_shift_m = float(np.sqrt(np.mean(np.sum(shift ** 2, axis=1))))

    def _record(self, due: FuseDue, inputs: Mapping, fused: Fused) -> None:
        rec = self.recorder
        for peer, m in inputs.items():
            if np.intersect1d(due.own.ids, m.map.ids).size:
                rec.note_fused(peer, due.step)
        for method, f in fused.maps.items():
            rec.fused_map(due.step, method, f)
        rec.fusion_finished(due.step)

    def _parts(self) -> dict:
        """The optional parts with a state of their own (None where the run has none)."""
        return {"trust": self.trust, "alignment": self.alignment, "drift": self.drift, "condenser": self.condenser,
                "sightings": self.sightings}

    def state_dict(self) -> dict:
        """Everything needed to go on as if never stopped (the filter, its rng, the record, the parts)."""
        return {"filter": self.filter.state_dict(), "frames": self.frames, "recorder": self.recorder.state_dict(),
                "last_t": self.last_t, **{k: None if v is None else v.state_dict() for k, v in self._parts().items()}}

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        self.filter.load_state_dict(d["filter"])
        self.frames = d["frames"]
        self.recorder.load_state_dict(d["recorder"])
        self.last_t = d.get("last_t", 0.0)
        for key, part in self._parts().items():
            if part is not None and d.get(key) is not None:
                part.load_state_dict(d[key])
