"""``MapUpdate``: a robot's particle summary in compact form, whole or as a delta.

A *full* update (``base`` None) carries every landmark of the robot's map; a *delta*
carries only the landmarks that differ from the full update ``(epoch, base)`` the sender
published before (``protocol.delta``), plus the ids it ``dropped`` since. Landmark
particle sets are compact (``protocol.compact``): identical neighbouring particles sent
once, positions as int16 offsets from a float32 origin where that is exact, float32
otherwise: the landmarks decode bit for bit to the summary sent. A new message kind next to
``MapSummary`` (``PROTOCOL_VERSION`` unchanged: every older message keeps its layout);
both travel on a robot's ``map`` key and share one seq stream (``protocol.guard``).
"""
from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np

from protocol.base import ArraySpec, Message, check_marginal, check_track, fail
from protocol.compact import MAX_EXP, RAW, Compact, distinct_positions, expand
from protocol.errors import BAD_WEIGHTS, NON_FINITE, SCHEMA, SHAPE
from protocol.fields import WEIGHT_SUM_TOL, Name, Uint
from protocol.messages import MapFrame

__all__ = ["MapUpdate"]


def _arr(dtype: str, *dims: str | int, nullable: bool = False):
    return Annotated[np.ndarray, ArraySpec(dtype, dims, nullable)]


def _sorted_ids(ids: np.ndarray, what: str) -> None:
    if (ids < 0).any() or (np.diff(ids) <= 0).any():
        fail(SCHEMA, f"{what} must be sorted, unique and >= 0")


class MapUpdate(Message):
    """A robot's compact particle summary (full, or a delta on one of its full ones).

    epoch : the sender's session id (new at every start): a full update is known as (epoch, seq).
    base : None for a full update; else the seq (< seq) of the full update of this epoch it
        applies to. pose (3,) float64 [m, m, rad]; weights (N,) float64 > 0, sum 1.
    ids (L,) int64 sorted unique >= 0: all landmarks (full) or those added/changed (delta);
    first_seen (L,) int64 in [0, step]; cov (L, 3) float32 xx, xy, yy [m^2];
    counts (L,) uint16 distinct positions per landmark in [1, N]; runs (S,) uint16 >= 1 run
    lengths of the landmarks with 1 < count < N (summing to N per landmark); origin (L, 2)
    float32 [m]; scale (L,) uint8 <= 160 (grid step 2**(scale - 20) m) or 255 (RAW); offsets
    (U, 2) int16 and raw (V, 2) float32 [m] the other distinct positions of the grid and RAW
    landmarks (U + V = sum(counts) - L); dropped (D,) int64 sorted unique ids removed since
    the base, not in ids (empty in a full update). Decoded positions (L, N, 2): ``protocol.compact``.
    marginal_ids (M,) int64 / marginal_mean (M, 2) float64 [m] / marginal_info (K, K) float64 [1/m^2]
    and track_t (TF,) float64 [s] / track_xy (TF, 2) float64 [m] / track_cov (TF, 2, 2) float64 [m^2]: as
    ``MapSummary``'s (``check_marginal``, ``check_track``), None without; whole in every update, full or delta.
    """

    kind: Literal["map_update"] = "map_update"
    robot: Name
    step: Uint
    seq: Uint
    t: float
    epoch: Uint
    base: Uint | None = None
    pose: _arr("float64", 3)
    weights: _arr("float64", "N")
    ids: _arr("int64", "L")
    first_seen: _arr("int64", "L")
    cov: _arr("float32", "L", 3)
    counts: _arr("uint16", "L")
    runs: _arr("uint16", "S")
    origin: _arr("float32", "L", 2)
    scale: _arr("uint8", "L")
    offsets: _arr("int16", "U", 2)
    raw: _arr("float32", "V", 2)
    dropped: _arr("int64", "D")
    frame: MapFrame = "shared"  # as ``MapSummary.frame``
    marginal_ids: _arr("int64", "M", nullable=True) = None  # the ddf marginal, as ``MapSummary``'s:
    marginal_mean: _arr("float64", "M", 2, nullable=True) = None  # whole in every update, full or delta
    marginal_info: _arr("float64", "K", "K", nullable=True) = None
    track_t: _arr("float64", "TF", nullable=True) = None  # the robot's track, as ``MapSummary``'s: whole in
    track_xy: _arr("float64", "TF", 2, nullable=True) = None  # every update, full or delta
    track_cov: _arr("float64", "TF", 2, 2, nullable=True) = None

    #: the codec bounds L * N * 2 (the expanded positions) by ``Limits.max_array_elems``
    expands: ClassVar[tuple[str | int, ...]] = ("L", "N", 2)

    @property
    def is_full(self) -> bool:
        """True for a full update (no base)."""
        return self.base is None

    @property
    def compact(self) -> Compact:
        """The landmark fields as a ``protocol.compact.Compact``."""
        return Compact(self.counts, self.runs, self.origin, self.scale, self.offsets, self.raw, self.cov)

    def expanded(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions (L, N, 2) float32 [m], covariances (L, 2, 2) float32 [m^2]) of the landmarks sent."""
        return expand(self.compact, len(self.weights))

    def _check(self) -> None:
        check_marginal(self)
        check_track(self)
        w = self.weights
        if w.size == 0 or (w <= 0).any() or abs(float(w.sum()) - 1.0) > WEIGHT_SUM_TOL:
            fail(BAD_WEIGHTS, "particle weights must be > 0 and sum to 1")
        _sorted_ids(self.ids, "ids")
        _sorted_ids(self.dropped, "dropped")
        if (self.first_seen < 0).any() or (self.first_seen > self.step).any():
            fail(SCHEMA, "first_seen must be in [0, step]")
        if self.base is None and self.dropped.size:
            fail(SCHEMA, "a full update drops nothing")
        if self.base is not None and self.base >= self.seq:
            fail(SCHEMA, "base must be an earlier seq")
        if np.isin(self.dropped, self.ids).any():
            fail(SCHEMA, "dropped ids must not be sent")
        if ((self.scale > MAX_EXP) & (self.scale != RAW)).any():
            fail(SCHEMA, f"scale exponents must be <= {MAX_EXP} or {RAW}")
        self._check_runs(len(w))
        if not np.isfinite(distinct_positions(self.compact)).all():
            fail(NON_FINITE, "decoded positions overflow float32")

    def _check_runs(self, n: int) -> None:
        """counts in [1, N], offsets/raw and runs sized by them, explicit runs >= 1 summing to N."""
        counts = self.counts.astype(np.int64)
        if (counts < 1).any() or (counts > n).any():
            fail(SHAPE, "counts must be in [1, N]")
        raw = self.scale == RAW
        for name, want in (("offsets", (counts[~raw] - 1).sum()), ("raw", (counts[raw] - 1).sum())):
            if len(getattr(self, name)) != want:
                fail(SHAPE, f"{len(getattr(self, name))} {name} rows for {want} distinct positions")
        explicit = np.where((counts > 1) & (counts < n), counts, 0)
        if len(self.runs) != explicit.sum():
            fail(SHAPE, f"{len(self.runs)} run lengths for {explicit.sum()} runs")
        if (self.runs == 0).any():
            fail(SHAPE, "run lengths must be >= 1")
        starts = np.cumsum(explicit) - explicit
        sums = np.add.reduceat(self.runs.astype(np.int64), starts[explicit > 0]) if self.runs.size else []
        if (np.asarray(sums) != n).any():
            fail(SHAPE, "run lengths of a landmark must sum to N")
