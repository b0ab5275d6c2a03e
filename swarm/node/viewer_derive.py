"""What ``cslam view`` derives from the messages before logging (pure: no Rerun, no Zenoh).

- :class:`ByteRates`: each robot's traffic [bytes/s] in and out, from the ``bytes_in`` /
  ``bytes_out`` counters of its consecutive Status messages over their receive-time difference;
- :func:`fusion_weights`: the mean weight each contributing robot got in a fused map;
- :class:`Membership`: whether a liveliness change is a robot (or the world) joining, being
  lost, or rejoining (its token back after it was lost);
- :func:`fault_texts`: the "fault injected" lines of a run's ``--fault RID=SPEC`` flags;
- :func:`ellipses`: covariance outlines, and :data:`PALETTE`, the robots' colours.

``swarm.node.viewer_log`` logs all of them.
"""
from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

MIN_RATE_DT_S = 0.2  # Status replies closer than this to the last one used give no rate
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
_CIRCLE = np.stack([np.cos(np.linspace(0, 2 * np.pi, 25)), np.sin(np.linspace(0, 2 * np.pi, 25))], axis=1)


class Presence(str, enum.Enum):
    """What a liveliness change means for the node whose token it is."""

    JOINED = "joined"
    LOST = "lost"
    REJOINED = "rejoined"


@dataclass(frozen=True)
class _Counters:
    pid: int
    wall_ns: int
    bytes_in: int
    bytes_out: int


class ByteRates:
    """Per robot, bytes/s between consecutive Status counters (see the module docstring).

    A new ``pid`` or a counter that went down (a restarted robot) starts over from the new
    counts, with no rate; a reply less than ``min_dt_s`` [s] after the last one used (a
    duplicate over another route) is skipped.
    """

    def __init__(self, min_dt_s: float = MIN_RATE_DT_S) -> None:
        self.min_dt_s = min_dt_s
        self.last: dict[str, _Counters] = {}

    def update(self, robot: str, pid: int, wall_ns: int, bytes_in: int, bytes_out: int) -> tuple[float, float] | None:
        """(in, out) [bytes/s] since ``robot``'s previous Status, received ``wall_ns`` [ns since
        the UNIX epoch] with counters ``bytes_in`` / ``bytes_out`` [bytes]; None for the first one."""
        now, last = _Counters(pid, wall_ns, bytes_in, bytes_out), self.last.get(robot)
        if last is None or pid != last.pid or bytes_in < last.bytes_in or bytes_out < last.bytes_out:
            self.last[robot] = now
            return None
        dt = (wall_ns - last.wall_ns) / 1e9
        if dt < self.min_dt_s:
            return None
        self.last[robot] = now
        return (bytes_in - last.bytes_in) / dt, (bytes_out - last.bytes_out) / dt


def fusion_weights(robots: list[str], weights: np.ndarray) -> dict[str, float]:
    """Contributing robot -> its mean weight over the fused map's landmarks.

    robots: the C robots that took part; weights: (L, C) float64 >= 0, the per-landmark robot
    weights of a FusedMapMessage. {} for an empty map (L = 0).
    """
    w = np.asarray(weights, np.float64)
    if w.ndim != 2 or w.shape[0] == 0 or w.shape[1] != len(robots):
        return {}
    return {r: float(m) for r, m in zip(robots, w.mean(axis=0))}


class Membership:
    """Joined / lost / rejoined from a stream of liveliness changes (a repeated change: None)."""

    def __init__(self) -> None:
        self.alive: set[str] = set()
        self.lost: set[str] = set()

    def change(self, who: str, alive: bool) -> Presence | None:
        """What ``who``'s token appearing (``alive``) or going means; None if nothing changed."""
        if alive:
            if who in self.alive:
                return None
            self.alive.add(who)
            if who in self.lost:
                self.lost.discard(who)
                return Presence.REJOINED
            return Presence.JOINED
        if who in self.lost and who not in self.alive:
            return None
        self.alive.discard(who)
        self.lost.add(who)
        return Presence.LOST


def fault_texts(specs: Iterable[str]) -> list[str]:
    """``["fault injected: r2 runs --fault offset:dx=5"]`` for ``--fault`` specs ``RID=SPEC``
    (specs without ``=`` are shown as given)."""
    out = []
    for text in specs:
        rid, sep, spec = str(text).partition("=")
        out.append(f"fault injected: {rid} runs --fault {spec}" if sep else f"fault injected: {text}")
    return out


def ellipses(xy: np.ndarray, cov: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """(L, 25, 2) closed outlines [m] of the ``sigma`` ellipses of covariances cov (L, 2, 2) [m^2] at xy (L, 2) [m]."""
    vals, vecs = np.linalg.eigh(np.asarray(cov, np.float64))
    axes = vecs * (sigma * np.sqrt(np.clip(vals, 0.0, None)))[:, None, :]
    return np.asarray(xy, np.float64)[:, None, :] + np.einsum("lij,kj->lki", axes, _CIRCLE)
