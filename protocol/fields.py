"""Field types shared by the wire messages: names, bounded numbers, numpy array fields and their helpers."""
from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field, StringConstraints

from protocol.base import ArraySpec, fail
from protocol.errors import SCHEMA

NAME_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"
Name = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]
Uint = Annotated[int, Field(ge=0, le=2**63 - 1)]
NonNeg = Annotated[float, Field(ge=0.0)]
Pair = Annotated[list[Name], Field(min_length=2, max_length=2)]
ExtraKey = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
Int64 = Annotated[int, Field(ge=-(2**63), le=2**63 - 1)]
ExtraVal = float | Int64 | Annotated[str, Field(max_length=256)] | bool | None
WEIGHT_SUM_TOL = 1e-6


def array_field(dtype: str, *dims: str | int, nullable: bool = False):
    """The annotation of a numpy field: exact ``dtype``, one dim per axis (int: fixed size, str:
    a symbol whose size agrees across the message's fields; ``ArraySpec``)."""
    return Annotated[np.ndarray, ArraySpec(dtype, dims, nullable)]


def as_rows(a) -> np.ndarray:
    """``a`` as (K, 2) float64 (an empty array of any shape: (0, 2))."""
    a = np.asarray(a, dtype=np.float64)
    return a.reshape(0, 2) if a.size == 0 else a


def no_rows() -> np.ndarray:
    """A read-only empty (0, 2) float64 array (the default of an optional (J, 2) field)."""
    a = np.zeros((0, 2))
    a.flags.writeable = False
    return a


def require_unique(items: list[str], what: str) -> None:
    """Raise a SCHEMA validation error (inside validators) if ``items`` repeats a name."""
    if len(set(items)) != len(items):
        fail(SCHEMA, f"{what} must be unique")
