"""What one robot records during a run (poses, maps at fusion rounds, fused maps), thread-safe.

The same ``Recorder`` sits in every ``swarm.core.robot.RobotCore``; at the end of a run its
``record()`` is the ``RobotRecord`` that ``swarm.run.result.build_run_result`` turns into
the run's metrics, whether the cores ran in one process or as Zenoh robots (then the
record travels as a ``protocol.results.RobotResult``).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from swarm.core.filter import LocalMap
from swarm.core.fusion.types import FusedMap

IdsXY = tuple[np.ndarray, np.ndarray]  # ids (L,), xy (L, 2) [m]


@dataclass
class RobotRecord:
    """One robot's run. traj_est : (T + 1, 3) pose per frame [m, m, rad] (row 0: the start);
    steps : the fusion rounds' steps; local[j] / fused[method][step] : maps at round j / step;
    final_local / final_fused[method] : the maps at the end; first_fused : peer -> first step
    at which a map of it sharing a landmark with ours was fused; trust_events : the changes of
    its peer trust in order (``swarm.core.fusion.trust.trust_change`` records)."""

    robot: str
    traj_est: np.ndarray
    steps: list[int]
    local: list[IdsXY]
    fused: dict[str, dict[int, IdsXY]]
    final_local: LocalMap | None
    final_fused: dict[str, FusedMap]
    first_fused: dict[str, int] = field(default_factory=dict)
    duplicates_dropped: int = 0
    trust_events: list[dict] = field(default_factory=list)


class Recorder:
    """Estimated pose per frame, maps at fusion rounds, final maps (thread-safe).

    frames : the robot's frame count; start : (3,) start pose; methods : fusion methods.
    """

    def __init__(self, robot: str, frames: int, start: np.ndarray, methods: tuple[str, ...]) -> None:
        self.robot, self.methods = robot, tuple(methods)
        self.traj = np.zeros((frames + 1, 3))
        self.traj[0] = start
        self.step = 0
        self.record_steps: list[int] = []
        self.local: list[IdsXY] = []
        self.fused: dict[str, dict[int, FusedMap]] = {m: {} for m in self.methods}
        self.fused_log: list[tuple[str, int]] = []  # (method, step) in the order recorded (a journal's cursor)
        self.final_local: LocalMap | None = None
        self.duplicates_dropped = 0
        self.filter_done = False
        self.fusion_done_step = 0
        self.first_fused: dict[str, int] = {}
        self.trust_events: list[dict] = []
        self.last_fusion_step = frames  # step of the run's last fusion round
        self.lock = threading.Lock()

    def pose(self, n: int, pose: np.ndarray) -> None:
        """The estimated pose (3,) after frame ``n``."""
        with self.lock:
            self.traj[n] = pose
            self.step = n

    def local_map(self, step: int, m: LocalMap) -> None:
        """The local map at a fusion round (the last one is also the final map)."""
        with self.lock:
            self.record_steps.append(step)
            self.local.append((np.asarray(m.ids, np.int64), np.asarray(m.xy, np.float64)))
            self.final_local = m

    def final_map(self, m: LocalMap) -> None:
        """The final local map, not at a round (datasets: the map after the last frame)."""
        with self.lock:
            self.final_local = m

    def fused_map(self, step: int, method: str, f: FusedMap) -> None:
        with self.lock:
            self.fused[method][step] = f
            self.fused_log.append((method, step))

    def note_fused(self, peer: str, step: int) -> None:
        """First step at which a map of ``peer`` sharing a landmark with ours was fused."""
        with self.lock:
            self.first_fused.setdefault(peer, step)

    def trust_event(self, ev: dict) -> None:
        """A change of a peer's trust state (a ``swarm.core.fusion.trust.trust_change`` record)."""
        with self.lock:
            self.trust_events.append(dict(ev))

    def fusion_finished(self, step: int) -> None:
        with self.lock:
            self.fusion_done_step = max(self.fusion_done_step, step)

    def done(self) -> bool:
        """True once the last frame is filtered and (if fusing) the last round is recorded."""
        with self.lock:
            return self.filter_done and (not self.methods or self.fusion_done_step >= self.last_fusion_step)

    def record(self) -> RobotRecord:
        """A copy of what is recorded so far."""
        with self.lock:
            fused = {m: {s: (f.ids, f.positions) for s, f in d.items()} for m, d in self.fused.items()}
            final = {m: d[max(d)] for m, d in self.fused.items() if d}
            return RobotRecord(self.robot, self.traj.copy(), list(self.record_steps), list(self.local), fused,
                               self.final_local, final, dict(self.first_fused), self.duplicates_dropped,
                               [dict(e) for e in self.trust_events])

    def state_dict(self) -> dict:
        """Everything recorded, for a checkpoint: ``head_state()`` and the per-round history."""
        with self.lock:
            return {**self._head(), "record_steps": list(self.record_steps), "local": list(self.local),
                    "fused": {m: dict(d) for m, d in self.fused.items()}}

    def _head(self) -> dict:
        """The state without the per-round history (empty lists in its place); call under the lock."""
        return {"traj": self.traj.copy(), "step": self.step, "record_steps": [], "local": [],
                "fused": {m: {} for m in self.methods}, "final_local": self.final_local,
                "duplicates_dropped": self.duplicates_dropped, "filter_done": self.filter_done,
                "fusion_done_step": self.fusion_done_step, "first_fused": dict(self.first_fused),
                "trust_events": [dict(e) for e in self.trust_events]}

    def history_since(self, mark: tuple[int, int]) -> tuple[dict, tuple[int, int]]:
        """What was recorded at rounds after ``mark`` (``(0, 0)``: all), for an append-only journal.

        Returns ``(chunk, mark')``: chunk = {"local": [(step, ids, xy)], "fused": [(method, step, FusedMap)]};
        ``head_state()`` plus the chunks in order rebuild ``state_dict()`` (``with_history``)."""
        with self.lock:
            n_local, n_fused = mark
            local = [(s, *m) for s, m in zip(self.record_steps[n_local:], self.local[n_local:])]
            fused = [(m, s, self.fused[m][s]) for m, s in self.fused_log[n_fused:]]
            return {"local": local, "fused": fused}, (len(self.local), len(self.fused_log))

    def head_state(self) -> dict:
        """``state_dict()`` without the per-round history (``history_since`` journals it)."""
        with self.lock:
            return self._head()

    @staticmethod
    def with_history(head: dict, chunks: list[dict]) -> dict:
        """The ``state_dict()`` that ``head`` (``head_state()``) and its journal ``chunks`` stand for."""
        d = {**head, "record_steps": [], "local": [], "fused": {m: dict(v) for m, v in head["fused"].items()}}
        for chunk in chunks:
            for step, ids, xy in chunk["local"]:
                d["record_steps"].append(step)
                d["local"].append((ids, xy))
            for method, step, f in chunk["fused"]:
                d["fused"].setdefault(method, {})[step] = f
        return d

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""
        with self.lock:
            self.traj[:] = d["traj"]
            self.step, self.record_steps, self.local = d["step"], list(d["record_steps"]), list(d["local"])
            self.fused = {m: dict(d["fused"].get(m, {})) for m in self.methods}
            self.fused_log = [(m, s) for m in self.methods for s in self.fused[m]]
            self.final_local, self.duplicates_dropped = d["final_local"], d["duplicates_dropped"]
            self.filter_done, self.fusion_done_step = d["filter_done"], d["fusion_done_step"]
            self.first_fused = dict(d["first_fused"])
            self.trust_events = [dict(e) for e in d.get("trust_events", [])]
