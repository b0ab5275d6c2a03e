"""Replay an MRCLAM run (``sim.mrclam``) as the ``Frame`` stream a robot's filter consumes.

Time (the time base and ground truth live in ``sim.mrclam_truth``; re-exported here)
    All times here are seconds *relative to the run's start* ``run.t0`` (the earliest
    ground-truth timestamp of any robot; Unix seconds). ``MrclamReplay.t0`` stores the offset.

Frames and controls
    MRCLAM's odometry rows are velocity *commands* (v, omega) that the robot holds until the next
    row (zero-order hold). Let the distinct odometry times in the window be k_0 < k_1 < ... < k_n.
    The replay's state 0 is at k_0 (``initial_pose`` is the ground truth there). Frame ``step`` i
    (1-based) ends at ``t`` and carries the control applied over ``(t - dt, t]``:
    for an ordinary interval that is ``t = k_i``, ``dt = k_i - k_{i-1}``, ``control`` = the
    command issued at k_{i-1}. So after consuming frames 1..i the filter's pose estimate should
    be compared with ``groundtruth_at(run, robot, frame.t)``. No frame has ``dt == 0``.

    Odometry rows sharing a timestamp (0-10 per robot in Dataset6) are collapsed: the last row at that
    time is the command in force afterwards (counted in ``counts.duplicate_odometry``).
    ``control_delay`` (default 0) optionally shifts all command times later, modelling the ~0.2 s
    actuation latency ``sim.mrclam_noise`` finds on Dataset6.

Long odometry gaps
    Odometry arrives in bursts with gaps up to ~1 s. An interval longer than ``max_gap`` is split
    into ``ceil(gap / max_gap)`` equal sub-steps, all holding the last command (frames whose ``t``
    is then not an odometry timestamp). Why hold and split: on Dataset6 the ground-truth speed
    through gaps > 0.3 s matches the held command (median |v_true - v_held| 0.004-0.011 m/s,
    versus 0.010-0.033 m/s for the *next* command and ~0.05 m/s for assuming a stop), so the
    robot really keeps executing it; splitting keeps every step short (Euler-discretised motion
    model and per-step noise stay valid) and gives measurements inside the gap a frame close to
    their own time. ``max_gap=None`` (or inf) disables splitting.

Measurements
    A measurement at time tm goes into the first frame with ``t >= tm`` (the next frame at/after
    it -- causal, as a live robot would process it at the next odometry tick; the lag is at most
    one step, <= ``max_gap``). Rows sharing a timestamp therefore always land together; rows of
    close timestamps within one step are batched too. ``z`` is (K, 2) = (range [m], bearing
    [rad]), ``ids`` the landmark index 0..L-1 (Dataset6: subject 6 -> 0, ..., 20 -> 14).
    Measurements of robots (subjects 1-5) are not put into ``z``: they are the frame's robot
    sightings (``robots_seen`` "r1".."r5", ``z_robots``), and are counted in
    ``counts.robot_measurements``. ``observed`` is True iff the frame has >= 1 landmark
    measurement (the MRCLAM camera only logs when it sees a barcode, so there are no empty
    observation epochs). Measurements before k_0 or after the last frame are counted in
    ``counts.out_of_window``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from swarm.core.frames import Frame
from sim.mrclam import MrclamRun
from sim.mrclam_truth import (WindowError, _odometry_knots, _rel, _robot, _s, _window, groundtruth_at, initial_pose,
                              landmark_positions)

__all__ = [
    "DEFAULT_MAX_GAP",
    "ReplayCounts",
    "MrclamReplay",
    "mrclam_frames",
    "initial_pose",
    "groundtruth_at",
    "landmark_positions",
]

DEFAULT_MAX_GAP = 0.1
"""[s] Longest control step the replay emits; ~7x the median odometry interval (0.010-0.015 s),
above the 99th percentile of Dataset6's odometry intervals (0.04-0.08 s)."""


@dataclass(frozen=True)
class ReplayCounts:
    """Book-keeping of one robot's replay.

    frames : frames yielded in total. observed_frames : frames with observed=True.
    landmark_measurements : rows put into some ``z``.
    robot_measurements : rows (inside the window) whose subject is a robot: not in ``z``.
    out_of_window : measurement rows outside the replay window (before state 0 / after the last frame).
    dropped_unknown : rows the loader dropped for unknown barcodes (``run.dropped[robot]``).
    duplicate_odometry : odometry rows superseded by a later row with the same timestamp.
    gaps_split : odometry intervals longer than ``max_gap``; substeps_added : extra frames they produced.
    max_dt : largest ``dt`` of any frame [s].
    """

    robot: str
    frames: int
    observed_frames: int
    landmark_measurements: int
    robot_measurements: int
    out_of_window: int
    dropped_unknown: int
    duplicate_odometry: int
    gaps_split: int
    substeps_added: int
    max_dt: float


class MrclamReplay(Iterator[Frame]):
    """Iterator of one robot's ``Frame`` s (see the module docstring), with its book-keeping.

    robot : id. t0 : the time offset [s, Unix] subtracted from the dataset's times.
    control_delay : [s] the commands' assumed latency (see ``mrclam_frames``).
    t_state0 : time [s, relative] of state 0 (the start of frame 1's control; ``initial_pose``).
    counts : ``ReplayCounts``. t, dt : (F,) the frames' times and durations (precomputed).
    ``len()`` is the number of frames not yet yielded.
    """

    def __init__(
        self,
        run: MrclamRun,
        robot: str | int,
        t_start: float | None = None,
        t_end: float | None = None,
        max_gap: float | None = DEFAULT_MAX_GAP,
        control_delay: float = 0.0,
    ):
        rd = _robot(run, robot)
        self.robot = rd.id
        self.t0 = float(run.t0)
        if max_gap is not None and not max_gap > 0:
            raise ValueError(f"max_gap must be > 0 (or None), got {max_gap}")
        self.control_delay = float(control_delay)
        knot_t, knot_u, n_dup = _odometry_knots(rd, self.t0, self.control_delay)
        a, b = _window(knot_t, t_start, t_end)
        if b - a < 1:
            raise WindowError(
                rd.id, f"fewer than two odometry samples between {_s(t_start, 'the start')} and "
                f"{_s(t_end, 'the end')} (its odometry spans {knot_t[0]:.3f}..{knot_t[-1]:.3f} s from the "
                f"run's start): replay a longer window (--duration)")
        kt, ku = knot_t[a : b + 1], knot_u[a : b + 1]
        length = np.diff(kt)
        n_int = length.shape[0]
        if max_gap is None or not np.isfinite(max_gap):
            m = np.ones(n_int, dtype=np.int64)
        else:
            m = np.maximum(1, np.ceil(length / max_gap - 1e-9)).astype(np.int64)
        interval = np.repeat(np.arange(n_int), m)
        j = np.arange(interval.shape[0]) - np.repeat(np.cumsum(m) - m, m) + 1  # 1..m within each
        t = kt[interval] + j * (length[interval] / m[interval])
        ends = j == m[interval]
        t[ends] = kt[interval[ends] + 1]  # interval ends exactly at the odometry time
        dt = np.diff(np.concatenate(([kt[0]], t)))
        self.t_state0 = float(kt[0])
        self.t = t
        self.dt = dt
        self._u = ku[:-1][interval]

        # measurements -> first frame at/after them
        ms = rd.measurements
        tm = _rel(ms.t, self.t0)
        inside = (tm >= kt[0]) & (tm <= t[-1])
        frame_of = np.searchsorted(t, tm, side="left")
        lm = inside & ~ms.is_robot
        lm_idx = np.flatnonzero(lm)
        ids_all = run.landmarks.index_of(ms.subject[lm_idx])
        self._z = np.column_stack([ms.range[lm_idx], ms.bearing[lm_idx]])
        self._ids = ids_all.astype(np.int64)
        fr = frame_of[lm_idx]
        # rows of frame f are self._z[self._lo[f]:self._hi[f]] (fr is non-decreasing)
        self._lo = np.searchsorted(fr, np.arange(t.shape[0]), side="left")
        self._hi = np.searchsorted(fr, np.arange(t.shape[0]), side="right")

        rob = np.flatnonzero(inside & ms.is_robot)  # robot sightings: first frame at/after them, like z
        self._zr = np.column_stack([ms.range[rob], ms.bearing[rob]])
        self._seen = [f"r{int(x)}" for x in ms.subject[rob]]
        self._rlo = np.searchsorted(frame_of[rob], np.arange(t.shape[0]), side="left")
        self._rhi = np.searchsorted(frame_of[rob], np.arange(t.shape[0]), side="right")

        self.counts = ReplayCounts(
            robot=rd.id,
            frames=int(t.shape[0]),
            observed_frames=int(np.unique(fr).shape[0]),
            landmark_measurements=int(lm_idx.shape[0]),
            robot_measurements=int((inside & ms.is_robot).sum()),
            out_of_window=int((~inside).sum()),
            dropped_unknown=int(run.dropped.get(rd.id, 0)),
            duplicate_odometry=n_dup,
            gaps_split=int((m > 1).sum()),
            substeps_added=int((m - 1).sum()),
            max_dt=float(dt.max()),
        )
        self._next = 0

    def __iter__(self) -> "MrclamReplay":
        return self

    def __len__(self) -> int:
        return int(self.t.shape[0]) - self._next

    def __next__(self) -> Frame:
        i = self._next
        if i >= self.t.shape[0]:
            raise StopIteration
        self._next = i + 1
        return self.frame(i)

    def frame(self, i: int, dt: float | None = None, step: int | None = None, first: int | None = None) -> Frame:
        """Frame i (0-based; its step i + 1 unless ``step``), its own dt [s] unless ``dt`` (a merged one);
        it carries the robot sightings of frames ``first``..i (default i alone: a merged frame's run)."""
        lo, hi = int(self._lo[i]), int(self._hi[i])
        rlo, rhi = int(self._rlo[i if first is None else first]), int(self._rhi[i])
        step = i + 1 if step is None else step
        dt = float(self.dt[i]) if dt is None else dt
        seen = {"robots_seen": tuple(self._seen[rlo:rhi]), "z_robots": self._zr[rlo:rhi].copy()} if rhi > rlo else {}
        if hi > lo:
            return Frame(robot=self.robot, step=step, t=float(self.t[i]), dt=dt, control=self._u[i].copy(),
                         observed=True, z=self._z[lo:hi].copy(), ids=self._ids[lo:hi].copy(), **seen)
        return Frame(robot=self.robot, step=step, t=float(self.t[i]), dt=dt, control=self._u[i].copy(), **seen)

    def observed(self) -> np.ndarray:
        """(F,) bool: frame i carries landmark measurements (from the not yet yielded ones on: all F)."""
        return self._hi > self._lo

    def same_control(self) -> np.ndarray:
        """(F - 1,) bool: frame i + 1 holds exactly the control of frame i."""
        return np.all(self._u[1:] == self._u[:-1], axis=1)


def mrclam_frames(
    run: MrclamRun,
    robot: str | int,
    t_start: float | None = None,
    t_end: float | None = None,
    max_gap: float | None = DEFAULT_MAX_GAP,
    control_delay: float = 0.0,
) -> MrclamReplay:
    """Frames of ``robot`` (``"r1".."r5"`` or 1..5) in time order; see the module docstring.

    t_start, t_end : window [s, relative to ``run.t0``]; state 0 is the first odometry time
        >= t_start, the last frame ends at the last odometry time <= t_end (None: whole run).
    max_gap : [s] longer odometry intervals are split into equal sub-steps holding the command.
    control_delay : [s] treat every command as taking effect this long after its timestamp
        (all frame times shift by it; measurements do not). Default 0 = the timestamps as logged;
        ``sim.mrclam_noise`` finds ~0.2 s actuation latency on Dataset6.
    Returns a ``MrclamReplay`` -- an iterator of ``Frame`` with ``.counts`` and ``.t0``.
    """
    return MrclamReplay(run, robot, t_start=t_start, t_end=t_end, max_gap=max_gap, control_delay=control_delay)
