"""Reading a cslam recording (layout: ``swarm.node.mcap_record``): check, entries, metadata, span.

Every reader raises :class:`RecordingReadError` (a ``ValueError`` whose text names the file
and what is wrong) instead of the mcap library's, zstd's or ``struct``'s own exceptions:

- ``not an MCAP file``: it does not start with the MCAP magic (or is empty);
- ``cut short``: it starts like MCAP but does not end with the magic (truncated, or its
  writer was killed; ``mcap recover`` may rescue the chunks written so far);
- ``not a cslam recording``: a complete MCAP file of another profile (``check`` only);
- ``corrupt``: complete at both ends, but a record or chunk does not parse, decompress or
  pass its CRC (chunk CRCs are validated).

``check(path)`` looks at the ends, the header and the summary only (cheap: no chunk is
read); a corrupt chunk inside the file shows only when a reader gets to it.
"""
from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

from swarm.node.mcap_keys import PROFILE, RUN_METADATA, Entry, Kind, Origin

MAGIC = b"\x89MCAP0\r\n"
_MAX_DETAIL = 160  # characters of the library's message kept in the error


class RecordingReadError(ValueError):
    """A recording that cannot be read: ``path`` and ``what`` is wrong (one line)."""

    def __init__(self, path: str | Path, what: str) -> None:
        super().__init__(f"cannot read recording {path}: {what}")
        self.path, self.what = str(path), what


def _read_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged file raises: the mcap library's errors and what its parsing lets through."""
    import zstandard  # noqa: PLC0415  lazy: with the mcap library (see ``_reader``)
    from mcap.exceptions import McapError  # noqa: PLC0415  lazy: as ``_reader``

    return (McapError, struct.error, zstandard.ZstdError, EOFError, ValueError, LookupError, MemoryError, OSError)


def _ends(path: str | Path) -> tuple[bytes, bytes]:
    """The first and the last 8 bytes of the file (the last b"" if it is too short to hold both)."""
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
        fh.seek(0, 2)
        if fh.tell() < 2 * len(MAGIC):
            return head, b""
        fh.seek(-len(MAGIC), 2)
        return head, fh.read(len(MAGIC))


def damage(path: str | Path, exc: BaseException) -> RecordingReadError:
    """The RecordingReadError of ``path``, whose reading raised ``exc``: what is wrong with it."""
    if isinstance(exc, RecordingReadError):
        return exc
    if isinstance(exc, FileNotFoundError):
        return RecordingReadError(path, "no such file")
    try:
        head, tail = _ends(path)
    except OSError as err:
        return RecordingReadError(path, err.strerror or str(err))
    if head != MAGIC:
        return RecordingReadError(path, "not an MCAP file (it does not start with the MCAP magic)")
    if tail != MAGIC:
        return RecordingReadError(path, "cut short: it does not end with the MCAP magic (truncated, or its writer "
                                        "was killed; `mcap recover` may rescue the chunks)")
    detail = f"{type(exc).__name__}: {exc}"[:_MAX_DETAIL]
    return RecordingReadError(path, f"corrupt MCAP data ({detail})")


def _reader(fh):
    from mcap.reader import make_reader  # noqa: PLC0415  lazy: the mcap library ~20 ms, only to read a recording

    return make_reader(fh, validate_crcs=True)


def check(path: str | Path) -> None:
    """RecordingReadError unless ``path`` is a complete MCAP file of profile ``cslam`` with a summary."""
    try:
        with open(path, "rb") as fh:
            reader = _reader(fh)
            profile = reader.get_header().profile
            summary = reader.get_summary()
    except _read_errors() as exc:
        raise damage(path, exc) from None
    if profile != PROFILE:
        raise RecordingReadError(path, f"an MCAP file, but not a cslam recording (profile {profile!r:.40})")
    if summary is None:
        raise RecordingReadError(path, "no summary section (cut short? `mcap recover` may rebuild it)")


def read_entries(path: str | Path, origins: set[Origin] | None = None,
                 kinds: set[Kind] | None = None, log_time_order: bool = True) -> Iterator[Entry]:
    """Every raw/liveliness message of the recording (views skipped), filtered by origin and kind
    (only the chunks holding wanted channels are read, when the file has its summary).
    RecordingReadError when the file turns out damaged, possibly after some entries."""
    try:
        yield from _entries(path, origins, kinds, log_time_order)
    except _read_errors() as exc:
        raise damage(path, exc) from None


def _entries(path, origins, kinds, log_time_order) -> Iterator[Entry]:
    want_origins = {o.value for o in (Origin if origins is None else origins)}
    want_kinds = None if kinds is None else {k.value for k in kinds}

    def wanted(meta: dict) -> bool:
        return meta.get("origin") in want_origins and (want_kinds is None or meta.get("kind") in want_kinds)

    with open(path, "rb") as fh:
        reader = _reader(fh)
        summary = reader.get_summary()
        topics = None if summary is None else sorted({c.topic for c in summary.channels.values() if wanted(c.metadata)})
        if topics == []:
            return
        for _schema, ch, msg in reader.iter_messages(topics=topics, log_time_order=log_time_order):
            meta = ch.metadata
            if not wanted(meta):
                continue
            yield Entry(ch.topic, Kind(meta["kind"]), Origin(meta["origin"]), meta.get("robot") or None,
                        meta.get("publisher", ""), msg.log_time, msg.publish_time, msg.data)


def span_s(path: str | Path) -> float:
    """Seconds from the first to the last message of the recording (its summary statistics)."""
    try:
        with open(path, "rb") as fh:
            summary = _reader(fh).get_summary()
    except _read_errors() as exc:
        raise damage(path, exc) from None
    stats = None if summary is None else summary.statistics
    if stats is None or not stats.message_count:
        return 0.0
    return (stats.message_end_time - stats.message_start_time) / 1e9


def read_metadata(path: str | Path, name: str = RUN_METADATA) -> dict[str, str]:
    """The ``name`` metadata record of the recording merged (later records win); {} if none."""
    out: dict[str, str] = {}
    try:
        with open(path, "rb") as fh:
            for record in _reader(fh).iter_metadata():
                if record.name == name:
                    out.update(record.metadata)
    except _read_errors() as exc:
        raise damage(path, exc) from None
    return out
