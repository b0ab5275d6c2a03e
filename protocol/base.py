"""Shared machinery of the wire models: the ``Message`` base and ``ArraySpec`` numpy fields.

Validation errors are raised inside pydantic as ``PydanticCustomError(<reason>)`` and
converted once, here, into :class:`protocol.errors.ProtocolError` with that reason
(pydantic's own type/missing/extra errors become ``"schema"``, non-finite floats
``"non_finite"``).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError, core_schema

from protocol.errors import NON_FINITE, REASONS, SCHEMA, SHAPE, VERSION, ProtocolError

PROTOCOL_VERSION = 1


def fail(reason: str, detail: str) -> None:
    """Raise a pydantic custom error of type ``reason`` (inside validators only)."""
    raise PydanticCustomError(reason, detail)


def error_from_validation(exc: ValidationError) -> ProtocolError:
    """Map a pydantic ``ValidationError`` to a ``ProtocolError``; the first error decides."""
    errs = exc.errors(include_url=False, include_input=False, include_context=False)
    first = errs[0] if errs else {"type": "", "loc": (), "msg": str(exc)}
    kind = first["type"]
    reason = kind if kind in REASONS else NON_FINITE if kind == "finite_number" else SCHEMA
    loc = ".".join(str(p) for p in first["loc"])
    return ProtocolError(reason, f"{exc.title}.{loc}: {first['msg']}" if loc else first["msg"])


def _readonly(a: np.ndarray) -> np.ndarray:
    """Read-only C-contiguous array nobody else can write through (copies unless already so).

    Kept as is: read-only arrays owning their data (e.g. another message's field) or viewing
    an immutable ``bytes`` (decoded payloads). Anything else is copied.
    """
    owner_ok = a.base is None or isinstance(a.base, bytes)
    if not a.flags.writeable and owner_ok and a.flags.c_contiguous:
        return a
    out = np.array(a, order="C", copy=True)
    out.flags.writeable = False
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    return type(a) is type(b) and a == b


@dataclass(frozen=True)
class ArraySpec:
    """Annotation metadata of a numpy field: exact dtype name and dims.

    dims : one entry per axis, an ``int`` (fixed size) or a ``str`` symbol (e.g. "N", "L")
        whose size must agree across all fields of a message.
    nullable : the field may be ``None``.
    """

    dtype: str
    dims: tuple[str | int, ...]
    nullable: bool = False

    @functools.cached_property
    def _np_dtype(self) -> np.dtype:
        return np.dtype(self.dtype)

    @functools.cached_property
    def _fixed(self) -> tuple[tuple[int, int], ...]:
        """(axis, size) of the fixed-size axes."""
        return tuple((axis, want) for axis, want in enumerate(self.dims) if isinstance(want, int))

    def check(self, a: np.ndarray) -> np.ndarray:
        """Validate dtype/ndim/fixed dims/finiteness of ``a``; return it read-only (copied unless
        already read-only and owned, ``_readonly``)."""
        if a.dtype != self._np_dtype:
            fail(SHAPE, f"dtype {a.dtype} != {self.dtype}")
        if a.ndim != len(self.dims):
            fail(SHAPE, f"ndim {a.ndim} != {len(self.dims)}")
        for axis, want in self._fixed:
            if a.shape[axis] != want:
                fail(SHAPE, f"axis {axis} has size {a.shape[axis]}, expected {want}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            fail(NON_FINITE, "array contains NaN or inf")
        return _readonly(a)

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        """Pydantic hook: an ``isinstance(np.ndarray)`` check followed by :meth:`check`."""
        schema = core_schema.no_info_after_validator_function(
            self.check, core_schema.is_instance_schema(np.ndarray))
        return core_schema.nullable_schema(schema) if self.nullable else schema


@functools.cache
def array_specs(cls: type[BaseModel]) -> dict[str, ArraySpec]:
    """The ``{field name: ArraySpec}`` of a message class, in declaration order."""
    return {name: meta for name, info in cls.model_fields.items()
            for meta in info.metadata if isinstance(meta, ArraySpec)}


class Message(BaseModel):
    """Base of every wire message: frozen, strict, no extra fields, finite floats.

    Subclasses declare ``kind: Literal[...]`` and may override ``_bound`` (sizes of dim
    symbols fixed by non-array fields) and ``_check`` (cross-field invariants, raised via
    :func:`fail`). Invalid input raises ``ProtocolError``. Equality compares arrays
    bit-exactly; messages with arrays are not hashable.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False)

    v: int = PROTOCOL_VERSION

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise error_from_validation(exc) from None

    # This __init__ only translates errors. Marked as pydantic marks its own, so that
    # ``model_validate`` (``parse``: every decoded payload) validates once instead of calling
    # it and validating the whole message a second time (measured: decode 181 -> ~100 us).
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    @classmethod
    def parse(cls, data: dict[str, Any]):
        """Validate a field dict (e.g. decoded from the wire); raise ProtocolError on failure."""
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise error_from_validation(exc) from None

    @field_validator("v")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != PROTOCOL_VERSION:
            fail(VERSION, f"unknown protocol version {v}")
        return v

    @model_validator(mode="after")
    def _consistent(self):
        bound = dict(self._bound())
        for name, spec in array_specs(type(self)).items():
            arr = getattr(self, name)
            for sym, size in zip(spec.dims, () if arr is None else arr.shape):
                if isinstance(sym, str) and bound.setdefault(sym, size) != size:
                    fail(SHAPE, f"{name}: size of {sym} is {size}, elsewhere {bound[sym]}")
        self._check()
        return self

    def replace(self, **changes: Any):
        """Validated copy with ``changes`` applied (``model_copy(update=)`` does not validate)."""
        return type(self)(**{**{k: getattr(self, k) for k in type(self).model_fields}, **changes})

    def __eq__(self, other: object) -> bool:
        """Same type and equal fields; arrays compare dtype, shape and bytes (bit-exact)."""
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, k), getattr(other, k)) for k in type(self).model_fields)

    def _bound(self) -> dict[str, int]:
        return {}

    def _check(self) -> None:
        return None


def _all_or_none(parts: tuple, together: str) -> bool:
    """True if every optional field of ``parts`` is there, False if none is; else a SCHEMA error
    saying ``together``."""
    if all(a is None for a in parts):
        return False
    if any(a is None for a in parts):
        fail(SCHEMA, together)
    return True


def check_marginal(msg) -> None:
    """The ddf marginal of a MapSummary / MapUpdate: none of marginal_ids (M,), marginal_mean (M, 2)
    [m] and marginal_info (K, K) [1/m^2], or all three with K = 2M, ids sorted unique >= 0 and the
    information symmetric with a positive diagonal."""
    if not _all_or_none((msg.marginal_ids, msg.marginal_mean, msg.marginal_info),
                        "marginal_ids, marginal_mean and marginal_info come together"):
        return
    ids, info = msg.marginal_ids, msg.marginal_info
    if info.shape != (2 * len(ids), 2 * len(ids)):
        fail(SCHEMA, f"marginal_info is {info.shape}, not 2M x 2M for M={len(ids)}")
    if (ids < 0).any() or (np.diff(ids) <= 0).any():
        fail(SCHEMA, "marginal_ids must be sorted, unique and >= 0")
    if not np.array_equal(info, info.T) or (np.diag(info) <= 0).any():
        fail(SCHEMA, "marginal_info must be symmetric with a positive diagonal")


TRACK_SYM_TOL = 1e-9  # |cov_xy - cov_yx| allowed in a track covariance, relative to its trace (float64 sums)


def check_track(msg) -> None:
    """The robot-sightings track of a MapSummary / MapUpdate: none of track_t (TF,) [s], track_xy
    (TF, 2) [m] and track_cov (TF, 2, 2) [m^2], or all three (equal TF: their shared dim symbol, a
    "shape" error), t finite (``ArraySpec``) and strictly increasing, each covariance symmetric
    (within ``TRACK_SYM_TOL`` times its trace) with a non-negative diagonal."""
    if not _all_or_none((msg.track_t, msg.track_xy, msg.track_cov), "track_t, track_xy and track_cov come together"):
        return
    t, cov = msg.track_t, msg.track_cov
    if (np.diff(t) <= 0).any():
        fail(SCHEMA, "track_t must be strictly increasing")
    diag = np.diagonal(cov, axis1=1, axis2=2)
    if (diag < 0).any():
        fail(SCHEMA, "track_cov must have a non-negative diagonal")
    if (np.abs(cov[:, 0, 1] - cov[:, 1, 0]) > TRACK_SYM_TOL * diag[:, 0] + TRACK_SYM_TOL * diag[:, 1]).any():
        fail(SCHEMA, "track_cov must be symmetric")
