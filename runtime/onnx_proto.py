"""A reader of the few ONNX ModelProto fields a bundle check needs, without the onnx package.

Protobuf wire format, read as views of the serialized bytes (no copies): :func:`read_onnx_header` takes the top
level's ``ir_version``, ``opset_import`` and ``metadata_props``; :func:`external_data_locations` walks every
tensor (initializers, sparse initializers, constant attributes, subgraphs, functions) for external-data files.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class OnnxHeader:
    """The top-level fields of an ONNX ModelProto that a bundle check needs (read without the onnx package)."""

    ir_version: int
    opsets: dict[str, int]
    metadata: dict[str, str]


def read_onnx_header(data: bytes) -> OnnxHeader:
    """Parse ``ir_version`` (field 1), ``opset_import`` (8) and ``metadata_props`` (14) of a serialized ModelProto.

    Protobuf wire format, top level only (the graph, field 7, is skipped unread: views, no copies). Raises ValueError on bytes that
    are not a ModelProto.
    """
    ir_version, opsets, metadata = 0, {}, {}
    for number, value in _message_fields(memoryview(data)):
        if number == 1 and isinstance(value, int):
            ir_version = value
        elif number == 8 and isinstance(value, memoryview):
            sub = dict(_message_fields(value))
            opsets[bytes(sub.get(1, b"")).decode()] = int(sub.get(2, 0))
        elif number == 14 and isinstance(value, memoryview):
            sub = dict(_message_fields(value))
            metadata[bytes(sub.get(1, b"")).decode()] = bytes(sub.get(2, b"")).decode()
    if ir_version <= 0:
        raise ValueError("no ir_version: not an ONNX model")
    return OnnxHeader(ir_version, opsets, metadata)


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(data):
            raise ValueError("truncated varint")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


#: Where ONNX TensorProtos sit, by message kind: field number -> kind of the sub-message (onnx.proto3).
_TENSOR_PATHS = {
    "model": {7: "graph", 25: "function"},
    "graph": {1: "node", 5: "tensor", 15: "sparse"},
    "node": {5: "attribute"},
    "attribute": {5: "tensor", 6: "graph", 10: "tensor", 11: "graph", 22: "sparse", 23: "sparse"},
    "function": {7: "node"},
    "sparse": {1: "tensor", 2: "tensor"},
}
#: TensorProto fields: external_data (13, key/value entries) and data_location (14; 1 = EXTERNAL).
_TENSOR_EXTERNAL_DATA, _TENSOR_DATA_LOCATION = 13, 14


def _message_fields(data: memoryview):
    """Yield (field number, int | memoryview) for each field of one protobuf message (no copies)."""
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
            yield number, value
        elif wire == 2:
            length, pos = _varint(data, pos)
            if pos + length > len(data):
                raise ValueError("truncated field")
            yield number, data[pos:pos + length]
            pos += length
        elif wire in (1, 5):
            pos += 8 if wire == 1 else 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")


def external_data_locations(model: bytes) -> set[str]:
    """The external-data file names of every tensor of a serialized ModelProto (initializers, sparse
    initializers, constant attributes, subgraphs and functions); empty when all data is inside the graph."""
    found: set[str] = set()
    stack = [("model", memoryview(model))]
    while stack:
        kind, data = stack.pop()
        if kind == "tensor":
            location = None
            for number, value in _message_fields(data):
                if number == _TENSOR_DATA_LOCATION and value == 1:
                    location = location or "?"
                elif number == _TENSOR_EXTERNAL_DATA and isinstance(value, memoryview):
                    entry = {k: bytes(v).decode(errors="replace") for k, v in _message_fields(value)
                             if isinstance(v, memoryview)}
                    if entry.get(1) == "location":
                        location = entry.get(2, "?")
            if location is not None:
                found.add(location)
            continue
        children = _TENSOR_PATHS[kind]
        for number, value in _message_fields(data):
            if number in children and isinstance(value, memoryview):
                stack.append((children[number], value))
    return found
