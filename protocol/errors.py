"""The one exception root of the protocol boundary: :class:`ProtocolError` with a reason code.

Every wire-side failure (decoding, validating, admitting a message) raises
``ProtocolError``; ``err.reason`` is always one of :data:`REASONS`, so a node can
count rejections per reason without parsing messages.
"""
from __future__ import annotations

MALFORMED = "malformed"
VERSION = "version"
SCHEMA = "schema"
SHAPE = "shape"
NON_FINITE = "non_finite"
TOO_LARGE = "too_large"
BAD_WEIGHTS = "bad_weights"
SPOOFED = "spoofed"
STALE = "stale"
DUPLICATE = "duplicate"
IMPLAUSIBLE_SEQ = "implausible_seq"

#: The fixed set of reason codes, in a stable order (use it to pre-fill counters).
REASONS: tuple[str, ...] = (
    MALFORMED,  # not msgpack, truncated, ext types, top level not a map
    VERSION,  # missing or unknown schema version ``v``
    SCHEMA,  # wrong type, missing/extra field, unknown kind, value out of range
    SHAPE,  # array dtype/ndim/shape mismatch, inconsistent sizes, data length
    NON_FINITE,  # NaN or +-inf in a float field or array
    TOO_LARGE,  # payload bytes or array sizes over the configured Limits
    BAD_WEIGHTS,  # particle/robot weights zero, negative or not normalised
    SPOOFED,  # payload sender differs from the key's robot (or key unparsable)
    STALE,  # seq below the last accepted one
    DUPLICATE,  # seq equal to the last accepted one: a second copy (a pull and a push of one map)
    IMPLAUSIBLE_SEQ,  # seq further ahead than the sender can have sent (protocol.guard)
)

_MAX_DETAIL = 160


class ProtocolError(Exception):
    """A message was rejected at the protocol boundary.

    reason : one of :data:`REASONS` (``ValueError`` if not, a programming error).
    detail : short human-readable explanation, flattened to one line and truncated.
    ``str(err)`` is ``"<reason>: <detail>"``.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown protocol error reason {reason!r}")
        self.reason = reason
        self.detail = _one_line(detail)
        super().__init__(f"{reason}: {self.detail}" if self.detail else reason)

    def __reduce__(self):  # keep picklable across processes (reason, detail)
        return (type(self), (self.reason, self.detail))


def _one_line(text: str) -> str:
    """Collapse whitespace/newlines and truncate to a short single line."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= _MAX_DETAIL else flat[: _MAX_DETAIL - 3] + "..."
