"""JSON schemas of a recording's raw channels (``swarm.node.mcap_record``), one per key kind.

A raw channel's messages are the codec's msgpack maps (``protocol.codec``); its schema, in
``jsonschema`` encoding, is the wire model's pydantic JSON schema with every numpy field
described as the codec's array map ``{dtype, shape, data}`` (dtype fixed, one shape entry
per dimension, data the raw little-endian C-order element bytes as msgpack bin).
Liveliness channels carry JSON ``{"key", "event"}``; a key of no known kind any bytes.
"""
from __future__ import annotations

import json

from pydantic.json_schema import GenerateJsonSchema

from protocol.base import array_specs
from protocol.codec import MESSAGE_TYPES


def _array_schema(spec) -> dict:
    dims = ", ".join(str(d) for d in spec.dims)
    env = {"type": "object", "additionalProperties": False, "required": ["dtype", "shape", "data"],
           "description": f"numpy array ({dims}) {spec.dtype}, little-endian C order",
           "properties": {"dtype": {"const": spec.dtype},
                          "shape": {"type": "array", "items": {"type": "integer", "minimum": 0},
                                    "minItems": len(spec.dims), "maxItems": len(spec.dims)},
                          "data": {"type": "string", "contentEncoding": "binary",
                                   "description": "msgpack bin: the raw element bytes"}}}
    return {"anyOf": [env, {"type": "null"}]} if spec.nullable else env


def model_schema(model_kind: str) -> bytes:
    """JSON schema (bytes) of the msgpack map of wire model ``model_kind`` (e.g. ``map_summary``)."""

    class _Gen(GenerateJsonSchema):
        def is_instance_schema(self, schema):  # numpy fields: replaced below
            return {}

    cls = MESSAGE_TYPES[model_kind]
    doc = cls.model_json_schema(schema_generator=_Gen)
    for name, spec in array_specs(cls).items():
        doc["properties"][name] = {"title": doc["properties"][name].get("title", name), **_array_schema(spec)}
    doc["$comment"] = "msgpack map (protocol.codec): fields in declaration order, v and kind first"
    return json.dumps(doc, sort_keys=True).encode()


_LIVELINESS_SCHEMA = {"title": "cslam.Liveliness", "type": "object", "required": ["key", "event"],
                      "properties": {"key": {"type": "string"}, "event": {"enum": ["put", "delete"]}}}
_OTHER_SCHEMA = {"title": "cslam.Other", "description": "a payload on a key of no known kind (any bytes)"}


def channel_schema(model: str | None, liveliness: bool = False) -> tuple[str, bytes]:
    """(schema name, JSON schema bytes) of a raw channel carrying wire model ``model`` (a kind
    literal such as ``map_summary``; None: no known kind), or of a liveliness channel."""
    if liveliness:
        return "cslam.Liveliness", json.dumps(_LIVELINESS_SCHEMA).encode()
    if model not in MESSAGE_TYPES:  # None, or a payload naming no kind we know
        return "cslam.Other", json.dumps(_OTHER_SCHEMA).encode()

    return f"cslam.{MESSAGE_TYPES[model].__name__}", model_schema(model)
