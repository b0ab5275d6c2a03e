"""Incremental map summaries: the sender's ``MapEncoder`` and the receiver's ``MapDecoder``.

Pure (no zenoh, no clock). The encoder turns each summary of a robot's map into a
``MapUpdate``: a *full* one on the first summary, when forced (a peer joined, resumed or
rejoined: ``force_full``), every ``full_every`` summaries, and whenever every landmark
changed; otherwise a *delta* that carries only the landmarks whose compact form differs
from the last full update (new ones included) and the ids dropped since. Deltas always
refer to the last full update, never to each other: a lost delta costs nothing, a lost
full one costs its receivers at most ``full_every`` summaries of that robot.

Exactness. "Differs" compares the decoded positions, covariances and first_seen bit by
bit, so a delta applied on its base gives bit for bit the map the full update of the same
summary gives, which is the summary itself (``protocol.compact`` is lossless), or with
``quantise`` the summary on the grid (within ``protocol.compact``'s bound). The per-summary
fields (the ddf marginal, the robot's track) go whole into every update, full or delta.

The decoder keeps, per robot, the last ``keep`` full updates it received, known by
(epoch, seq): a restarted sender has a new epoch, so its deltas never land on its former
session's maps. A delta whose base it does not hold is refused (``take`` returns None,
counted in ``refused``) until the next full update.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from protocol.codec import DEFAULT_LIMITS, Limits
from protocol.compact import Compact, compact, expand, select
from protocol.errors import SHAPE, TOO_LARGE, ProtocolError
from protocol.mapupdate import MapUpdate
from protocol.messages import MapFrame, MapSummary
from swarm.core.fusion.types import RobotMap

FULL_EVERY = 4  # summaries between full updates, at most (bench/wire_size.py: 4, 8, 16 cost the same)


@dataclass(frozen=True)
class Encoded:
    """One summary encoded: ``sent`` to publish (full or delta), ``full`` the full update of
    the same summary and seq (the answer to a map query: it needs no base)."""

    sent: MapUpdate
    full: MapUpdate


@dataclass(frozen=True)
class _Base:
    """What the last full update said, decoded: seq, ids (L,), positions (L, N, 2) float32,
    cov (L, 3) float32, first_seen (L,) int64."""

    seq: int
    ids: np.ndarray
    positions: np.ndarray
    cov: np.ndarray
    first_seen: np.ndarray


def _same_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(L,) bool: rows of a and b (L, ...) equal bit for bit."""
    return (a.reshape(len(a), -1).view(np.uint8) == b.reshape(len(b), -1).view(np.uint8)).all(axis=1)


class MapEncoder:
    """Sender state of one robot: the last full update it published, summaries since then.

    robot : the sender's name; epoch : its session id (random per start, 0..2**63-1);
    full_every : a full update at least every so many summaries (>= 1; 1: always full);
    quantise : put positions on ``protocol.compact``'s grid first (lossy, within its bound;
        off: lossless, and summaries already on the grid cost the same).
    ``fulls`` / ``deltas`` count the updates made.
    """

    def __init__(self, robot: str, epoch: int, full_every: int = FULL_EVERY, quantise: bool = False,
                 frame: MapFrame = "shared") -> None:
        if full_every < 1:
            raise ValueError("full_every must be >= 1")
        self.robot, self.epoch, self.full_every, self.quantise = robot, epoch, full_every, quantise
        self.frame = frame  # ``protocol.messages.MapFrame`` of every update
        self.fulls = self.deltas = 0
        self._base: _Base | None = None
        self._since = 0
        self._forced = False

    def force_full(self) -> None:
        """Make the next update full (a peer joined, resumed or rejoined and holds no base)."""
        self._forced = True

    def encode(self, m: RobotMap, step: int, seq: int, t: float, pose: np.ndarray) -> Encoded:
        """Encode summary ``m`` (L landmarks, N particles) of ``step`` as update ``seq`` at time ``t`` [s];
        pose (3,) [m, m, rad]. Raises ValueError if ``m`` cannot be compacted (N > 65535)."""
        c = compact(m.positions, m.covariances, exact=not self.quantise)
        ids, first_seen = np.asarray(m.ids, np.int64), np.asarray(m.first_seen, np.int64)
        head = {"robot": self.robot, "step": step, "seq": seq, "t": float(t), "epoch": self.epoch,
                "pose": np.asarray(pose, np.float64), "weights": np.asarray(m.weights, np.float64),
                "frame": self.frame, **marginal_fields(m), **track_fields(m)}
        full = _update(head, ids, first_seen, c)
        n = len(head["weights"])
        positions, _ = expand(c, n)
        changed = self._changed(ids, positions, c.cov, first_seen, n)
        if changed is None or changed.all():
            self._base = _Base(seq, ids, positions, c.cov, first_seen)
            self._since, self._forced = 1, False
            self.fulls += 1
            return Encoded(full, full)
        self._since += 1
        self.deltas += 1
        dropped = self._base.ids[~np.isin(self._base.ids, ids)]
        delta = _update(head, ids[changed], first_seen[changed], select(c, changed, n), self._base.seq, dropped)
        return Encoded(delta, full)

    def _changed(self, ids, positions, cov, first_seen, n: int) -> np.ndarray | None:
        """(L,) bool landmarks differing from the base (None: a full update is due)."""
        b = self._base
        if b is None or self._forced or self._since >= self.full_every or b.positions.shape[1:] != (n, 2):
            return None
        j = np.minimum(np.searchsorted(b.ids, ids), max(len(b.ids) - 1, 0))
        known = np.flatnonzero((j < len(b.ids)) & (b.ids[j] == ids)) if len(b.ids) else np.zeros(0, np.int64)
        same = np.zeros(len(ids), bool)
        jk = j[known]
        same[known] = (_same_rows(positions[known], b.positions[jk]) & _same_rows(cov[known], b.cov[jk])
                       & (first_seen[known] == b.first_seen[jk]))
        return ~same


def _update(head: dict, ids: np.ndarray, first_seen: np.ndarray, c: Compact, base: int | None = None,
            dropped: np.ndarray | None = None) -> MapUpdate:
    """The MapUpdate of ``head`` (robot, step, seq, t, epoch, pose, weights) and landmarks ``c``."""
    return MapUpdate(**head, base=base, ids=ids, first_seen=first_seen, cov=c.cov, counts=c.counts, runs=c.runs,
                     origin=c.origin, scale=c.scale, offsets=c.offsets, raw=c.raw,
                     dropped=np.zeros(0, np.int64) if dropped is None else np.asarray(dropped, np.int64))


class MapDecoder:
    """Receiver state: per robot the last ``keep`` full updates, decoded (see the module doc).

    limits : the merged map of a delta must fit ``limits.max_array_elems`` (else "too_large").
    ``refused`` counts deltas without their base; ``fulls`` / ``deltas`` those decoded.
    """

    def __init__(self, keep: int = 2, limits: Limits = DEFAULT_LIMITS) -> None:
        if keep < 1:
            raise ValueError("keep must be >= 1")
        self.keep, self.limits = keep, limits
        self.refused = self.fulls = self.deltas = 0
        self._held: dict[str, OrderedDict[tuple[int, int], MapSummary]] = {}

    def take(self, u: MapUpdate) -> MapSummary | None:
        """The map ``u`` stands for, as a MapSummary (positions (L, N, 2) float32); None if ``u``
        is a delta whose base is not held. Raises ProtocolError ("shape": N differs from the
        base's; "too_large": merged map over the limits; any MapSummary check)."""
        if u.is_full:
            positions, cov = u.expanded()
            s = _summary(u, u.ids, u.first_seen, positions, cov)
            held = self._held.setdefault(u.robot, OrderedDict())
            held[(u.epoch, u.seq)] = s
            while len(held) > self.keep:
                held.popitem(last=False)
            self.fulls += 1
            return s
        base = self._held.get(u.robot, {}).get((u.epoch, u.base))
        if base is None:
            self.refused += 1
            return None
        s = self._apply(u, base)
        self.deltas += 1
        return s

    def forget(self, robot: str) -> None:
        """Drop every full update held of ``robot``."""
        self._held.pop(robot, None)

    def _apply(self, u: MapUpdate, base: MapSummary) -> MapSummary:
        """Delta ``u`` on full map ``base``: base's landmarks not resent nor dropped, and u's."""
        n = len(u.weights)
        if len(base.weights) != n:
            raise ProtocolError(SHAPE, f"delta of N={n} on a base of N={len(base.weights)}")
        keep = ~np.isin(base.ids, u.ids) & ~np.isin(base.ids, u.dropped)
        if (int(keep.sum()) + len(u.ids)) * n * 2 > self.limits.max_array_elems:
            raise ProtocolError(TOO_LARGE, "merged map over max_array_elems")
        positions, cov = u.expanded()
        ids = np.concatenate([base.ids[keep], u.ids])
        order = np.argsort(ids, kind="stable")
        return _summary(u, ids[order], np.concatenate([base.first_seen[keep], u.first_seen])[order],
                        np.concatenate([base.positions[keep], positions])[order],
                        np.concatenate([base.covariances[keep], cov])[order])


def _summary(u: MapUpdate, ids, first_seen, positions, cov) -> MapSummary:
    """The MapSummary of update ``u``'s header with these landmarks."""
    return MapSummary(robot=u.robot, step=u.step, seq=u.seq, t=u.t, pose=u.pose, weights=u.weights,
                      ids=ids, first_seen=first_seen, positions=positions, covariances=cov, frame=u.frame,
                      marginal_ids=u.marginal_ids, marginal_mean=u.marginal_mean, marginal_info=u.marginal_info,
                      track_t=u.track_t, track_xy=u.track_xy, track_cov=u.track_cov)


def marginal_fields(m: RobotMap) -> dict:
    """The marginal_* fields of a message carrying summary ``m`` (empty without a condensed marginal)."""
    c = m.condensed
    if c is None:
        return {}
    return {"marginal_ids": np.asarray(c.ids, np.int64), "marginal_mean": np.asarray(c.mean, np.float64),
            "marginal_info": np.asarray(c.info, np.float64)}


def track_fields(m: RobotMap) -> dict:
    """The track_* fields of a message carrying summary ``m`` (empty without a track): track_t (TF,) [s],
    track_xy (TF, 2) [m], track_cov (TF, 2, 2) [m^2], float64."""
    tr = m.track
    if tr is None:
        return {}
    return {"track_t": np.asarray(tr.t, np.float64), "track_xy": np.asarray(tr.xy, np.float64),
            "track_cov": np.asarray(tr.cov, np.float64)}
