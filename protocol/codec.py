"""msgpack codec of the wire messages; ``decode`` is the hardened receive boundary.

Layout: one msgpack map per message, ``{field: value}`` in declaration order (``v`` and
``kind`` first). A numpy field is a map ``{"dtype": str, "shape": [int, ...], "data":
bin}`` with dtype from :data:`ALLOWED_DTYPES` and data little-endian, C order.
A class whose arrays stand for a larger one (``MapUpdate.expands``: the (L, N, 2) positions
it decodes to) has that size checked against ``Limits.max_array_elems`` from the headers too.

``decode`` raises only :class:`protocol.errors.ProtocolError`. Order of checks:
payload size (before unpacking) -> msgpack with bounded lengths and no ext types
("malformed") -> top-level map -> version ``v`` ("version") -> ``kind`` ("schema") ->
array headers: dtype/shape/limits ("schema"/"shape"/"too_large", before any array is
built) -> model validation. Decoded arrays are read-only and never alias the input: each is a
view of the immutable ``bytes`` msgpack made for its field.
"""
from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass
from typing import Any, TypeVar

import msgpack
import numpy as np

from protocol.base import PROTOCOL_VERSION, ArraySpec, Message, array_specs
from protocol.errors import MALFORMED, SCHEMA, SHAPE, TOO_LARGE, VERSION, ProtocolError
from protocol.events import ChaosEvent
from protocol.framebatch import SensorFrames
from protocol.mapupdate import MapUpdate
from protocol.messages import MESSAGE_TYPES as CORE_TYPES
from protocol.results import RobotResult, TruthLog

__all__ = ["ALLOWED_DTYPES", "Limits", "DEFAULT_LIMITS", "MESSAGE_TYPES", "encode", "decode"]

#: kind literal -> model class: every wire message (``protocol.messages``, ``protocol.mapupdate``),
#: the end-of-run collection messages (``protocol.results``), up's chaos events
#: (``protocol.events``) and a paced world's frame bursts (``protocol.framebatch``); the decoder's dispatch table
MESSAGE_TYPES: dict[str, type[Message]] = {**CORE_TYPES, "map_update": MapUpdate, "robot_result": RobotResult,
                                           "truth_log": TruthLog, "chaos_event": ChaosEvent,
                                           "sensor_frames": SensorFrames}

ALLOWED_DTYPES = ("float32", "float64", "int16", "int32", "int64", "bool", "uint8", "uint16")
_WIRE = {name: np.dtype(name).newbyteorder("<") for name in ALLOWED_DTYPES}  # little-endian on the wire
_NAME = {np.dtype(name): name for name in ALLOWED_DTYPES}  # native dtype -> its name
_ENVELOPE = frozenset(("dtype", "shape", "data"))
_MAX_NDIM = 8
_DIM_LIMIT = {"N": "max_particles", "L": "max_landmarks", "K": "max_landmarks",
              "M": "max_landmarks", "D": "max_landmarks", "J": "max_robots", "TF": "max_track",
              "B": "max_batch", "BR": "max_batch"}

M = TypeVar("M", bound=Message)
Expected = type[Message] | tuple[type[Message], ...] | None


@dataclass(frozen=True)
class Limits:
    """Receive-side size limits.

    max_bytes : payload size [bytes], checked before unpacking.
    max_particles : particle count N of a MapSummary or MapUpdate.
    max_landmarks : landmark/observation counts L, K, M (and D, ids a MapUpdate drops).
    max_array_elems : elements of any single array (and size of any axis), and of the
        positions (L, N, 2) a MapUpdate expands to.
    max_robots : robots J one SensorFrame says it measured (robot sightings).
    max_track : frames TF of the track a MapSummary or MapUpdate carries (a round's frames).
    max_batch : frames B of one SensorFrames (a paced world's burst).
    """

    max_bytes: int = 8 * 1024 * 1024
    max_particles: int = 10_000
    max_landmarks: int = 10_000
    max_array_elems: int = 1 << 22
    max_robots: int = 1_000
    max_track: int = 100_000
    max_batch: int = 10_000


DEFAULT_LIMITS = Limits()


def encode(msg: Message, limits: Limits | None = None) -> bytes:
    """Serialise a message to msgpack bytes.

    limits : if given, raise ``ProtocolError("too_large")`` when the payload exceeds
        ``limits.max_bytes`` (so a sender notices what receivers would reject).
    Raises TypeError if ``msg`` is not a protocol message.
    """
    if not isinstance(msg, Message):
        raise TypeError(f"not a protocol message: {type(msg).__name__}")
    fields = {name: _pack(getattr(msg, name)) for name in type(msg).model_fields}
    data = msgpack.packb(fields, use_bin_type=True)
    if limits is not None and len(data) > limits.max_bytes:
        raise ProtocolError(TOO_LARGE, f"{len(data)} bytes > {limits.max_bytes}")
    return data


def _pack(value: Any) -> Any:
    """A numpy array as its envelope {dtype name, shape, little-endian bytes}; anything else as is."""
    if not isinstance(value, np.ndarray):
        return value
    name = _NAME.get(value.dtype) or value.dtype.name  # numpy's dtype.name is slow (a Python property)
    return {"dtype": name, "shape": list(value.shape),
            "data": np.ascontiguousarray(value, dtype=value.dtype.newbyteorder("<")).tobytes()}


def decode(data: bytes, expected: type[M] | tuple[type[Message], ...] | None = None,
           limits: Limits = DEFAULT_LIMITS) -> M:
    """Decode and validate one payload.

    data : the raw payload (bytes, bytearray or memoryview).
    expected : if given, the message must be of this class, or of one of these classes (else "schema").
    limits : size limits, see :class:`Limits`.
    Returns the validated, frozen message. Raises ``ProtocolError`` and nothing else.
    """
    try:
        return _decode(data, expected, limits)
    except ProtocolError:
        raise
    except Exception as exc:  # boundary: whatever slipped through is a malformed payload
        raise ProtocolError(MALFORMED, f"{type(exc).__name__}: {exc}") from None


def _decode(data: Any, expected: Expected, limits: Limits) -> M:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(MALFORMED, f"payload is {type(data).__name__}, not bytes")
    size = memoryview(data).nbytes
    if size > limits.max_bytes:
        raise ProtocolError(TOO_LARGE, f"{size} bytes > {limits.max_bytes}")
    top = _unpack(data, size)
    cls = _message_class(top, expected)
    fields = dict(top)
    for name, spec in array_specs(cls).items():
        if isinstance(fields.get(name), dict):
            fields[name] = _array(name, fields[name], spec, limits)
    _check_expansion(cls, fields, limits)
    return cls.parse(fields)


def _refuse_ext(code: int, data: bytes) -> Any:
    raise ProtocolError(MALFORMED, f"msgpack ext type {code} not allowed")


def _unpack(data: Any, size: int) -> dict:
    """msgpack-decode with every length bounded by the payload size; no ext types."""
    try:
        top = msgpack.unpackb(
            data, raw=False, use_list=True, strict_map_key=True, ext_hook=_refuse_ext,
            max_str_len=size, max_bin_len=size, max_array_len=size, max_map_len=size,
            max_ext_len=0)
    except ProtocolError:
        raise
    except Exception as exc:
        raise ProtocolError(MALFORMED, f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(top, dict):
        raise ProtocolError(MALFORMED, f"top level is {type(top).__name__}, not a map")
    if not all(isinstance(k, str) for k in top):
        raise ProtocolError(SCHEMA, "field names must be strings")
    return top


def _message_class(top: dict, expected: Expected) -> type[Message]:
    """Check ``v`` then ``kind``; return the model class to validate with."""
    v = top.get("v")
    if type(v) is not int or v != PROTOCOL_VERSION:
        raise ProtocolError(VERSION, f"unsupported version {v!r:.20}")
    kind = top.get("kind")
    cls = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ProtocolError(SCHEMA, f"unknown kind {kind!r:.40}")
    allowed = expected if isinstance(expected, tuple) else (expected,)
    if expected is not None and cls not in allowed:
        raise ProtocolError(SCHEMA, f"got {kind}, expected {' or '.join(c.__name__ for c in allowed)}")
    return cls


def _array(name: str, env: dict, spec: ArraySpec, limits: Limits) -> np.ndarray:
    """Build a read-only array from an envelope after checking header and limits (a view of the
    payload's bytes: nothing is copied)."""
    if env.keys() != _ENVELOPE:
        raise ProtocolError(SCHEMA, f"{name}: array map needs keys dtype, shape, data")
    dtype, shape, data = env["dtype"], env["shape"], env["data"]
    if not isinstance(dtype, str) or not isinstance(data, bytes) or not _int_list(shape):
        raise ProtocolError(SCHEMA, f"{name}: bad array header types")
    wire = _WIRE.get(dtype)
    if wire is None:
        raise ProtocolError(SHAPE, f"{name}: dtype {dtype!r:.20} not allowed")
    if len(shape) > _MAX_NDIM or any(d < 0 for d in shape):
        raise ProtocolError(SHAPE, f"{name}: bad shape")
    _check_limits(name, shape, spec, limits)
    if len(data) != math.prod(shape) * wire.itemsize:
        raise ProtocolError(SHAPE, f"{name}: {len(data)} data bytes do not fit shape {shape}")
    arr = np.ndarray(shape, dtype=wire, buffer=data)  # its base is the (immutable) bytes
    return arr if sys.byteorder == "little" else arr.astype(np.dtype(dtype))


def _int_list(shape: Any) -> bool:
    return isinstance(shape, list) and all(type(d) is int for d in shape)


def _check_limits(name: str, shape: list[int], spec: ArraySpec, limits: Limits) -> None:
    """Reject arrays over ``limits`` from the header alone (nothing allocated yet)."""
    cap = limits.max_array_elems
    if max(shape, default=0) > cap or math.prod(shape) > cap:
        raise ProtocolError(TOO_LARGE, f"{name}: shape {shape} over {cap} elements")
    for axis, sym, attr in _limited_axes(spec):
        limit = getattr(limits, attr)
        if axis < len(shape) and shape[axis] > limit:
            raise ProtocolError(TOO_LARGE, f"{name}: {sym}={shape[axis]} over limit {limit}")


@functools.cache
def _limited_axes(spec: ArraySpec) -> tuple[tuple[int, str, str], ...]:
    """(axis, dim symbol, ``Limits`` field) of the axes of ``spec`` that a limit caps."""
    return tuple((axis, sym, _DIM_LIMIT[sym]) for axis, sym in enumerate(spec.dims)
                 if isinstance(sym, str) and sym in _DIM_LIMIT)


def _check_expansion(cls: type[Message], fields: dict, limits: Limits) -> None:
    """Reject a message whose arrays expand (``cls.expands``) to more than ``max_array_elems``."""
    dims = getattr(cls, "expands", ())
    if not dims:
        return
    sizes: dict[str, int] = {}
    for name, spec in array_specs(cls).items():
        if isinstance(fields.get(name), np.ndarray):
            sizes.update({sym: size for sym, size in zip(spec.dims, fields[name].shape)
                          if isinstance(sym, str) and sym not in sizes})
    total = math.prod(d if isinstance(d, int) else sizes.get(d, 0) for d in dims)
    if total > limits.max_array_elems:
        raise ProtocolError(TOO_LARGE, f"{cls.__name__} expands to {total} elements > {limits.max_array_elems}")
