"""``cslam view``'s decoding and Rerun logging (pure: no Zenoh; feed it keys and payloads).

``SwarmView(rec)`` logs into a ``rerun.RecordingStream``; ``feed(key, payload, wall_ns)``
decodes one wire message (``protocol.codec``) and logs it, ``liveliness`` logs a robot or
the world joining / leaving. Entities (2D, metres)::

    world/landmarks                       Points2D     true landmarks (truth log / ground truth)
    robots/R/trajectory/estimate          LineStrips2D poses of R's map summaries so far
    robots/R/trajectory/true              LineStrips2D R's true trajectory so far (truth log; until
                                                       one came, the poses of ground-truth replies)
    robots/R/pose                         Points2D     R's latest estimated pose
    robots/R/landmarks                    Points2D     R's landmark estimates (means over particles)
    robots/R/landmarks/covariance         LineStrips2D 2-sigma ellipses of their covariances
    robots/R/landmarks/particles          Points2D     every particle's landmark xy (``particles=True`` only)
    robots/R/fused/M                      Points2D     R's fused map of method M
    metrics/landmark_err_m/M/R            Scalars      mean landmark error [m] of R's map (M =
                                                       fastslam2: local; else fused), once truth is known
    metrics/neff/R, metrics/fusion_round_ms/R  Scalars from R's Status
    metrics/bytes_per_s/in/R, .../out/R   Scalars      R's traffic [bytes/s] between consecutive Status
    metrics/fusion_weight/M/R/C           Scalars      mean weight robot C got in R's fused map of method M
    events                                TextLog      joined / lost / rejoined (liveliness), fault
                                                       injected (--fault specs, up's ChaosEvents),
                                                       undecodable messages

Derived values: ``swarm.node.viewer_derive``.

Timelines: ``step`` (the message's world step) and ``wall`` (receive time, UNIX seconds).
"""
from __future__ import annotations

import json

import numpy as np

from protocol.codec import decode
from protocol.errors import ProtocolError
from swarm.node.mcap_record import Kind, Origin, classify, read_entries, read_metadata
from swarm.node.mcap_views import landmark_means
from swarm.node.viewer_derive import (PALETTE, ByteRates, Membership, Presence, ellipses, fault_texts,
                                      fusion_weights)


class SwarmView:
    """Decodes swarm messages and logs them to ``rec`` (a ``rerun.RecordingStream``);
    ``particles``: also log every particle's landmark positions (large)."""

    def __init__(self, rec, particles: bool = False) -> None:
        self.rec, self.particles = rec, particles
        self.rates = ByteRates()
        self.members = Membership()
        self.truth: np.ndarray | None = None  # (M, 2) true landmarks, row i = landmark i
        self.est: dict[str, list[tuple[float, float]]] = {}  # estimated xy of each map summary
        self.true: dict[str, list[tuple[float, float]]] = {}  # true xy of each ground-truth reply
        self.true_complete: set[str] = set()  # robots whose whole true trajectory a truth log gave
        self.colors: dict[str, tuple[int, int, int]] = {}
        self.counts: dict[str, int] = {}  # messages logged per kind
        from protocol.delta import MapDecoder  # noqa: PLC0415  lazy: ~4 ms, not at cslam start-up

        self.maps = MapDecoder()  # robots' full MapUpdates, the bases of their deltas (--map-wire compact)

    def _color(self, robot: str) -> tuple[int, int, int]:
        return self.colors.setdefault(robot, PALETTE[len(self.colors) % len(PALETTE)])

    def _time(self, step: int | None, wall_ns: int) -> None:
        if step is not None:
            self.rec.set_time("step", sequence=int(step))
        self.rec.set_time("wall", timestamp=wall_ns / 1e9)

    def feed(self, key: str, payload: bytes, wall_ns: int) -> str | None:
        """Decode and log one message received on ``key``; returns its kind literal (None if skipped)."""
        if classify(key).kind in (Kind.OTHER, Kind.ALIVE):
            return None
        try:
            msg = decode(payload)
        except ProtocolError as exc:
            self.event(f"undecodable message on {key}: {exc}", wall_ns, "WARN")
            return None
        handler = getattr(self, f"_on_{msg.kind}", None)
        if handler is None:
            return None
        handler(msg, wall_ns)
        self.counts[msg.kind] = self.counts.get(msg.kind, 0) + 1
        return msg.kind

    def event(self, text: str, wall_ns: int, level: str = "INFO") -> None:
        """A text log entry on ``events``."""
        import rerun as rr  # noqa: PLC0415  lazy: rerun ~0.8 s, `cslam view` only

        self._time(None, wall_ns)
        self.rec.log("events", rr.TextLog(text, level=level))

    def liveliness(self, key: str, alive: bool, wall_ns: int) -> None:
        """A robot's or the world's liveliness token appeared (``alive``) or went (repeats: not logged)."""
        who = classify(key).robot or "world"
        change = self.members.change(who, alive)
        if change is not None:
            self.event(f"{who} {change.value}", wall_ns, "WARN" if change is Presence.LOST else "INFO")

    def faults(self, specs: list[str], wall_ns: int) -> None:
        """A "fault injected" event (step 0: from the start; ``wall_ns`` [ns since the UNIX epoch])
        for each ``--fault RID=SPEC`` of the run."""
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        for text in fault_texts(specs):
            self._time(0, wall_ns)
            self.rec.log("events", rr.TextLog(text, level="WARN"))

    # ---------------------------------------------------------------- per message kind

    def _on_map_summary(self, msg, wall_ns: int) -> None:
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        r, color = msg.robot, self._color(msg.robot)
        self._time(msg.step, wall_ns)
        self.est.setdefault(r, []).append((float(msg.pose[0]), float(msg.pose[1])))
        self.rec.log(f"robots/{r}/trajectory/estimate", rr.LineStrips2D([self.est[r]], colors=[color]))
        self.rec.log(f"robots/{r}/pose", rr.Points2D([msg.pose[:2]], colors=[color], radii=[0.3], labels=[r]))
        xy = landmark_means(msg.positions, msg.weights)
        self.rec.log(f"robots/{r}/landmarks", rr.Points2D(xy, colors=[color], radii=[0.15],
                                                           class_ids=np.asarray(msg.ids, np.uint16)))
        self.rec.log(f"robots/{r}/landmarks/covariance",
                     rr.LineStrips2D(ellipses(xy, msg.covariances), colors=[color], radii=[0.02]))
        if self.particles:
            n = msg.positions.shape[1]
            self.rec.log(f"robots/{r}/landmarks/particles",
                         rr.Points2D(msg.positions.reshape(-1, 2), colors=[color], radii=[0.03],
                                     class_ids=np.repeat(np.asarray(msg.ids, np.uint16), n)))
        self._error("fastslam2", r, msg.ids, xy)

    def _on_map_update(self, msg, wall_ns: int) -> None:
        """A compact map (full or delta): shown as the MapSummary it stands for, once its base is held."""
        try:
            summary = self.maps.take(msg)
        except ProtocolError as exc:
            self.event(f"map update of {msg.robot} not applicable: {exc}", wall_ns, "WARN")
            return
        if summary is not None:
            self._on_map_summary(summary, wall_ns)

    def _on_fused_map(self, msg, wall_ns: int) -> None:
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        self._time(msg.step, wall_ns)
        self.rec.log(f"robots/{msg.robot}/fused/{msg.method}",
                     rr.Points2D(msg.positions, colors=[self._color(msg.robot)], radii=[0.2],
                                 class_ids=np.asarray(msg.ids, np.uint16)))
        self._error(msg.method, msg.robot, msg.ids, msg.positions)
        for peer, w in fusion_weights(msg.robots, msg.weights).items():
            self.rec.log(f"metrics/fusion_weight/{msg.method}/{msg.robot}/{peer}", rr.Scalars(w))

    def _on_chaos_event(self, msg, wall_ns: int) -> None:
        """``cslam up --chaos`` fired an action (``protocol.events.ChaosEvent``)."""
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        self._time(msg.fired_step, wall_ns)
        self.rec.log("events", rr.TextLog(f"fault injected: {msg.text()}", level="WARN"))

    def _on_truth_log(self, msg, wall_ns: int) -> None:
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        self._time(msg.step, wall_ns)
        self._landmarks(np.asarray(msg.landmarks, np.float64))
        for i, r in enumerate(msg.robots):
            self.true_complete.add(r)
            self.rec.log(f"robots/{r}/trajectory/true",
                         rr.LineStrips2D([msg.traj[i, :, :2]], colors=[self._color(r)], radii=[0.03]))

    def _on_ground_truth(self, msg, wall_ns: int) -> None:
        """Truth of one step: the landmarks, and the true poses appended (until a truth log has them all)."""
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        self._time(msg.step, wall_ns)
        ids = msg.landmark_ids()
        truth = np.full((int(ids.max()) + 1 if len(ids) else 0, 2), np.nan)
        truth[ids] = msg.landmarks
        self._landmarks(truth)
        for r, pose in zip(msg.robots, msg.poses):
            if r in self.true_complete:
                continue
            pts = self.true.setdefault(r, [])
            pts.append((float(pose[0]), float(pose[1])))
            self.rec.log(f"robots/{r}/trajectory/true", rr.LineStrips2D([pts], colors=[self._color(r)], radii=[0.03]))

    def _on_status(self, msg, wall_ns: int) -> None:
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        if msg.role != "robot":
            return
        self._time(msg.step, wall_ns)
        if msg.neff is not None:
            self.rec.log(f"metrics/neff/{msg.id}", rr.Scalars(msg.neff))
        if msg.fusion_round_ms is not None:
            self.rec.log(f"metrics/fusion_round_ms/{msg.id}", rr.Scalars(msg.fusion_round_ms))
        rates = self.rates.update(msg.id, msg.pid, wall_ns, msg.bytes_in, msg.bytes_out)
        if rates is not None:
            self.rec.log(f"metrics/bytes_per_s/in/{msg.id}", rr.Scalars(rates[0]))
            self.rec.log(f"metrics/bytes_per_s/out/{msg.id}", rr.Scalars(rates[1]))

    def _landmarks(self, truth: np.ndarray) -> None:
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        if self.truth is not None and self.truth.shape == truth.shape and np.array_equal(self.truth, truth):
            return
        self.truth = truth
        ok = np.isfinite(truth).all(axis=1)
        self.rec.log("world/landmarks", rr.Points2D(truth[ok], colors=[(0, 0, 0)], radii=[0.25],
                                                   class_ids=np.flatnonzero(ok).astype(np.uint16)))

    def _error(self, method: str, robot: str, ids, xy) -> None:
        """Mean landmark error [m] of a map (ids (L,), xy (L, 2)) once the truth is known."""
        import rerun as rr  # noqa: PLC0415  lazy: rerun

        from swarm.core.metrics import map_errors  # noqa: PLC0415  lazy: ~2 ms, once the truth is known

        if self.truth is None:
            return
        ids = np.asarray(ids, np.int64)
        keep = ids < len(self.truth)
        keep[keep] &= np.isfinite(self.truth[ids[keep]]).all(axis=1)
        err = map_errors(ids[keep], np.asarray(xy)[keep], self.truth)["mean_err_m"]
        if np.isfinite(err):
            self.rec.log(f"metrics/landmark_err_m/{method}/{robot}", rr.Scalars(err))


def feed_recording(view: SwarmView, path, faults: tuple[str, ...] | list[str] = ()) -> int:
    """Feed every raw entry of a recording (``swarm.node.mcap_record``) to ``view``, after the
    "fault injected" events of its ``cslam.run`` faults and of ``faults`` (more ``RID=SPEC``);
    returns the count of entries. ``swarm.node.mcap_read.RecordingReadError`` if the file is
    damaged (possibly part way)."""
    recorded = [f for f in read_metadata(path).get("faults", "").split(";") if f]
    faults = recorded + [f for f in faults if f not in recorded]
    n = 0
    for e in read_entries(path):
        if n == 0:
            view.faults(faults, e.log_ns)
        if e.origin is Origin.LIVELINESS:
            view.liveliness(e.topic, json.loads(e.payload).get("event") == "put", e.log_ns)
        else:
            view.feed(e.topic, e.payload, e.log_ns)
        n += 1
    return n
