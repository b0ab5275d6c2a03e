"""A dataset run's plan (UTIAS MRCLAM): every robot's frames on a common clock, and the rounds.

Every process derives the same plan from the run folder (``plan``): the in-process replay
(``swarm.run.dataset``), the world that publishes the frames and every robot process.
Robots start from their ground-truth pose at their first odometry sample (the usual
practice for this dataset) and use the unicycle model. The robots' frames are merged in
time order and re-stepped on a common clock of ``TICK`` seconds, so that first-observation
"steps" are comparable across robots (TMP-CSLAM's ``a`` stays a rate per 0.025 s). A fusion
round runs every ``fuse_every_s`` of dataset time, before the first frame at or after it:
the rounds after a robot's frame n are the ones its state after n frames takes part in.
Measurements of other robots travel in the frames as robot sightings (``Frame.robots_seen``).
"""
from __future__ import annotations

import dataclasses
import heapq
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from sim.mrclam import DatasetError, load_run
from sim.replay import initial_pose, landmark_positions, mrclam_frames
from sim.scenario import RobotSpec, Scenario
from swarm.core.frames import Frame
from swarm.core.params import Params

TICK = 0.025  # [s] common step of the replay clock (the paper's control period)
MAX_MERGED_DT = 0.1  # [s] longest frame made by merging frames with the same control
FUSE_EVERY_S = 2.0  # [s] default period of the fusion rounds

# Command latency the replay models [s]: none, the logged times (the robots' ~0.18 s lag did not
# help the filter when modelled; docs/design.md section 5).
CONTROL_DELAY_S = 0.0

# Filter noise for MRCLAM: sigma_v [m/s], sigma_g the unicycle's angular-rate noise [rad/s],
# sigma_r [m], sigma_b [rad] per step. The control noise is the 1 s-window error of
# sim.mrclam_noise times sqrt(steps per second): that error is strongly time-correlated, so
# per-step white noise must be this large to cover one second of drift. The gate and the
# delayed initialisation of ``Params`` stay off. Why these values: docs/design.md section 5.
MRCLAM_PARAMS = Params(sigma_v=0.06, sigma_g=0.12, sigma_r=0.15, sigma_b=0.03, particles=100)


def merged_runs(dt: Sequence[float], same: np.ndarray, observed: np.ndarray,
                max_dt: float = MAX_MERGED_DT) -> tuple[list[int], list[float]]:
    """The rule of ``coalesce`` on arrays: frames (F,) of durations dt [s], ``same`` (F - 1,) True
    where frame i + 1 holds frame i's control, ``observed`` (F,). Returns the last frame of each
    merged run and the run's summed dt [s], added left to right: a run ends at an observation,
    before a frame with another control, or before its dt would exceed ``max_dt`` [s]."""
    ends, dts, acc = [], [], None
    dt, same, observed = [float(x) for x in dt], same.tolist(), observed.tolist()
    for i, d in enumerate(dt):
        if acc is not None and (not same[i - 1] or acc + d > max_dt):
            ends.append(i - 1)
            dts.append(acc)
            acc = None
        acc = d if acc is None else acc + d
        if observed[i]:
            ends.append(i)
            dts.append(acc)
            acc = None
    if acc is not None:
        ends.append(len(dt) - 1)
        dts.append(acc)
    return ends, dts


def coalesce(frames, max_dt: float = MAX_MERGED_DT) -> Iterator[Frame]:
    """Merge runs of consecutive frames that hold the same control into one frame (``merged_runs``).

    A run ends at an observation (which the merged frame carries, with the robot sightings of
    the whole run) or when its summed dt
    would exceed ``max_dt`` [s].  With a held (v, omega) one Euler step over the summed dt
    differs from the separate steps by < 1e-4 m at MRCLAM speeds (|omega dt| <= 0.05 rad),
    and the filter runs 3-6x fewer predicts. The merged frame is its last frame with the summed dt.
    """
    frames = list(frames)
    same = np.array([np.array_equal(b.control, a.control) for a, b in zip(frames, frames[1:])], dtype=bool)
    ends, dts = merged_runs([f.dt for f in frames], same, np.array([f.observed for f in frames], dtype=bool),
                            max_dt)
    first = 0
    for i, d in zip(ends, dts):
        f, run = frames[i], frames[first : i + 1]
        first = i + 1
        if any(g.robots_seen for g in run[:-1]):  # the run's robot sightings go with it
            f = dataclasses.replace(f, robots_seen=sum((g.robots_seen for g in run), ()),
                                    z_robots=np.concatenate([g.z_robots for g in run]))
        yield f if d == f.dt else dataclasses.replace(f, dt=d)


def tick_of(t: float) -> int:
    """The common-clock step of a frame at time ``t`` [s]: max(1, round(t / TICK))."""
    return max(1, int(round(t / TICK)))


def _restepped(rid: str, replay) -> Iterator[tuple[float, str, Frame]]:
    """(t [s], rid, frame) of ``replay``'s merged frames (``merged_runs``), stepped on the common tick."""
    ends, dts = merged_runs(replay.dt, replay.same_control(), replay.observed())
    first = 0
    for i, d in zip(ends, dts):
        t = float(replay.t[i])
        yield t, rid, replay.frame(i, dt=d, step=tick_of(t), first=first)
        first = i + 1


def select_robots(run, robots: Sequence[str] | None) -> list[str]:
    """The robots of ``run`` to replay: ``robots`` in the order given, or all (sorted) if None.

    DatasetError (a bad-input error) for an empty list, a repeated id or an id the run lacks.
    """
    have = sorted(run.robots)
    if robots is None:
        return have
    robots = list(robots)
    bad = sorted({r for r in robots if r not in run.robots})
    if not robots or bad or len(set(robots)) != len(robots):
        why = "no robots" if not robots else (f"unknown {bad}" if bad else "a robot named twice")
        raise DatasetError("--robots", f"{','.join(robots) or '(empty)'}: {why}; the run has {', '.join(have)}")
    return robots


@dataclass(frozen=True)
class RobotPlan:
    """One robot's part: its frame count, the round ticks after its frame n (n = 0..frames)."""

    frames: int
    rounds_after: dict
    last_round: int  # tick of the run's last round (0: none)


@dataclass
class DatasetPlan:
    """frames[r] : robot r's frames (tick steps), order : the robot of each merged frame in time
    order; rounds : round ticks; scenario : steps = the last frame's tick."""

    folder: str
    run: object
    scenario: Scenario
    frames: dict[str, list[Frame]]
    times: dict[str, np.ndarray]
    order: list[str]
    rounds: list[int]
    robot: dict[str, RobotPlan]
    counts: dict

    def with_known_starts(self, known: bool) -> DatasetPlan:
        """This plan with its robots' filters started at the ground truth (True) or at the origins
        of their own frames (False: ``--unknown-starts``); the truth keeps the ground-truth starts."""
        return dataclasses.replace(self, scenario=dataclasses.replace(self.scenario, known_starts=known))

    def result_scenario(self) -> Scenario:
        """The scenario as a run reports it (steps = the last round's tick)."""
        return dataclasses.replace(self.scenario, steps=self.rounds[-1] if self.rounds else 0)

    def extra(self) -> dict:
        """Dataset facts for metrics.json."""
        return {"folder": self.folder, "frames": len(self.order), "replay_counts": self.counts,
                "dropped_unknown_barcodes": dict(self.run.dropped), "tick_s": TICK}


def plan(folder: str | Path, t_end: float | None = None, fuse_every_s: float = FUSE_EVERY_S,
         robots: Sequence[str] | None = None, params: Params = MRCLAM_PARAMS,
         control_delay: float = CONTROL_DELAY_S) -> DatasetPlan:
    """The replay plan of an MRCLAM run folder (first ``t_end`` seconds, ``robots`` or all).

    control_delay [s] : the robots execute each command this long after its timestamp
    (``sim.replay.mrclam_frames``); the start pose is the ground truth when the first one acts.
    """
    run = load_run(folder)
    robots = select_robots(run, robots)
    starts = {r: initial_pose(run, r, control_delay=control_delay) for r in robots}
    specs = tuple(RobotSpec(r, starts[r], starts[r][None, :2], 1) for r in robots)
    sc = Scenario(f"mrclam-{Path(folder).name}", np.asarray(landmark_positions(run)), specs, 1, params)
    replays = {r: mrclam_frames(run, r, t_end=t_end, control_delay=control_delay) for r in robots}
    merged = heapq.merge(*[_restepped(r, replays[r]) for r in robots], key=lambda x: (x[0], x[1]))
    frames, times = {r: [] for r in robots}, {r: [] for r in robots}
    order, rounds, after = [], [], {r: {} for r in robots}
    next_round = fuse_every_s
    for t, rid, f in merged:
        while t >= next_round:
            rounds.append(int(round(next_round / TICK)))
            for r in robots:
                after[r].setdefault(len(frames[r]), []).append(rounds[-1])
            next_round += fuse_every_s
        frames[rid].append(f)
        times[rid].append(t)
        order.append(rid)
    last = rounds[-1] if rounds else 0
    per = {r: RobotPlan(len(frames[r]), {n: tuple(k) for n, k in after[r].items()}, last) for r in robots}
    steps = max((f.step for fs in frames.values() for f in fs), default=0)
    counts = {r: dataclasses.asdict(rep.counts) for r, rep in replays.items()}
    return DatasetPlan(str(folder), run, dataclasses.replace(sc, steps=steps), frames,
                       {r: np.asarray(v) for r, v in times.items()}, order, rounds, per, counts)
