"""The MCAP layout of a cslam recording and its streaming writer (readers: ``swarm.node.mcap_read``).

One MCAP file holds one run as seen from one process (``cslam record``):

- raw channels: topic = the concrete Zenoh key (``cslam/S/map/r1``), message encoding
  ``msgpack``, data = the exact payload bytes (replaying them is bit-exact). Every key kind
  (:class:`Kind`) has one schema, ``cslam.<Model>`` in ``jsonschema`` encoding: the pydantic
  model's JSON schema with each numpy field described as the codec's array map
  ``{dtype, shape, data}``. Channel metadata: ``kind``, ``origin`` (:class:`Origin`: a
  published ``sample``, a ``reply`` to the recorder's own query, or a ``liveliness``
  event), ``robot``, ``publisher`` (the Zenoh id the sample carried, else the robot id of
  the key, else ``world``), ``swarm``. A key answered by two publishers (a restarted
  robot) gets one channel per publisher, same topic.
- liveliness channels: topic = the token key, ``json`` ``{"key", "event": "put"|"delete"}``.
- JSON view channels under ``/view/...`` (``swarm.node.mcap_views``) for Foxglove.
- metadata record ``cslam.run``: what the recorder was told about the run (scenario,
  seed, ...), all values strings.

Times: ``log_time`` = receive time, ``publish_time`` = the sample's Zenoh timestamp when
it has one (else equal to log_time), both ns since the UNIX epoch.

The key layout (``Kind``, ``Origin``, ``classify``, ``Entry``) lives in ``swarm.node.mcap_keys``
and the readers (``check``, ``read_entries``, ``read_metadata``, ``span_s``, whose damaged-file
error is ``RecordingReadError``) in ``swarm.node.mcap_read``; both are re-exported here.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, BinaryIO

from swarm.node.mcap_keys import (MODEL_OF, PROFILE, RUN_METADATA, Entry, KeyInfo, Kind, Origin, classify,
                                  payload_kind, rename_swarm)
from swarm.node.mcap_read import RecordingReadError, check, read_entries, read_metadata, span_s
from swarm.node.mcap_schemas import channel_schema

__all__ = ["PROFILE", "RUN_METADATA", "RAW_ENCODING", "CHUNK_BYTES", "MODEL_OF", "Kind", "Origin", "KeyInfo",
           "Entry", "classify", "payload_kind", "rename_swarm", "RecordingWriter", "RecordingReadError", "check",
           "read_entries", "read_metadata", "span_s"]

RAW_ENCODING = "msgpack"
CHUNK_BYTES = 1 << 20  # the writer holds at most this much uncompressed data in memory


class RecordingWriter:
    """Streaming MCAP writer of a recording (use in a ``with`` block; ``close`` finishes the file).

    Data goes out in zstd chunks of :data:`CHUNK_BYTES`; only the chunk being built and the
    index records stay in memory.
    """

    def __init__(self, path: str | Path, chunk_bytes: int = CHUNK_BYTES) -> None:
        from mcap.writer import CompressionType, Writer  # noqa: PLC0415  lazy: the mcap library ~15 ms, to write only

        self.path = Path(path)
        self._fh: BinaryIO = open(self.path, "wb")
        self._w = Writer(self._fh, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="cslam record")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.payload_bytes = 0

    def schema(self, name: str, data: bytes) -> int:
        """Id of schema ``name`` (``jsonschema`` encoding), registered on first use."""
        if name not in self._schemas:
            self._schemas[name] = self._w.register_schema(name, "jsonschema", data)
        return self._schemas[name]

    def _raw_channel(self, topic: str, origin: Origin, publisher: str, model: str | None = None) -> int:
        """The channel of raw payloads of wire model ``model`` (default: the key kind's) on ``topic``."""
        info = classify(topic)
        model = model or MODEL_OF.get(info.kind)
        cid = self._channels.get((topic, origin, publisher, model))
        if cid is None:
            sid = self.schema(*channel_schema(model, origin is Origin.LIVELINESS))
            meta = {"kind": info.kind.value, "origin": origin.value, "publisher": publisher,
                    "swarm": info.swarm, "robot": info.robot or ""}
            encoding = "json" if origin is Origin.LIVELINESS else RAW_ENCODING
            cid = self._channels[(topic, origin, publisher, model)] = self._w.register_channel(topic, encoding, sid,
                                                                                              meta)
        return cid

    def raw(self, key: str, payload: bytes, log_ns: int, pub_ns: int | None = None,
            publisher: str | None = None, origin: Origin = Origin.SAMPLE) -> None:
        """Record ``payload`` (exact bytes) received on ``key``; publisher default: robot or world."""
        info = classify(key)
        pub = publisher or info.robot or "world"
        # MapSummary or MapUpdate; SensorFrame or a paced world's SensorFrames burst
        model = payload_kind(payload) if info.kind in (Kind.MAP, Kind.FRAMES) else None
        self._add(self._raw_channel(key, origin, pub, model), payload, log_ns, pub_ns)

    def liveliness(self, key: str, alive: bool, log_ns: int) -> None:
        """Record a liveliness token appearing (``alive``) or going on ``key``."""
        data = json.dumps({"key": key, "event": "put" if alive else "delete"}).encode()
        self._add(self._raw_channel(key, Origin.LIVELINESS, classify(key).robot or "world"), data, log_ns, None)

    def view(self, topic: str, schema_name: str, schema: bytes, obj: Any, log_ns: int) -> None:
        """Record ``obj`` as a JSON message on view channel ``topic`` with schema ``schema_name``."""
        cid = self._channels.get((topic, "json"))
        if cid is None:
            sid = self.schema(schema_name, schema)
            cid = self._channels[(topic, "json")] = self._w.register_channel(topic, "json", sid, {"origin": "view"})
        self._add(cid, json.dumps(obj, separators=(",", ":")).encode(), log_ns, None)

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record; values are stored as strings (None dropped)."""
        self._w.add_metadata(name, {k: str(v) for k, v in data.items() if v is not None})

    def _add(self, cid: int, data: bytes, log_ns: int, pub_ns: int | None) -> None:
        seq = self._seq[cid] = self._seq.get(cid, -1) + 1
        self._w.add_message(cid, log_time=log_ns, data=data, publish_time=pub_ns or log_ns,
                            sequence=seq & 0xFFFFFFFF)
        self.messages += 1
        self.payload_bytes += len(data)

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._fh.closed:
            return
        try:
            self._w.finish()
        finally:
            self._fh.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
