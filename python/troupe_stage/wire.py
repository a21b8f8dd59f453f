"""The wire form of Troupe's messages, read from `schemas.json` (printed from the Rust definitions by
`troupe-schemas-json`; a Rust test fails when this copy is stale).

A sample is a `MessageHeader` (the iceoryx2 user header) and a byte payload holding the message's
arrays back to back, each on a 16-byte boundary. `decode` makes numpy arrays over the payload
without copying; `layout` and `write_arrays` lay a message out in a loaned payload.
"""

from __future__ import annotations

import ctypes
import json
from dataclasses import dataclass
from importlib import resources
from typing import Any, Mapping

import numpy as np

SPEC: dict[str, Any] = json.loads(
    resources.files(__package__).joinpath("schemas.json").read_text()
)

ARRAY_ALIGN: int = SPEC["array_align"]
MAX_ARRAYS: int = SPEC["max_arrays"]
FLAG_END_OF_STREAM: int = SPEC["flag_end_of_stream"]
REGION_COUNT: int = SPEC["region_count"]
MESH_KIND_BODY: int = SPEC["mesh_kinds"]["Body"]

_CTYPES = {
    "u8": ctypes.c_uint8,
    "u16": ctypes.c_uint16,
    "u32": ctypes.c_uint32,
    "u64": ctypes.c_uint64,
    "i32": ctypes.c_int32,
    "i64": ctypes.c_int64,
    "f32": ctypes.c_float,
    "f64": ctypes.c_double,
}
_NUMPY = {
    "u8": "<u1",
    "u16": "<u2",
    "u32": "<u4",
    "u64": "<u8",
    "i32": "<i4",
    "i64": "<i8",
    "f32": "<f4",
    "f64": "<f8",
}


def _header_class() -> type[ctypes.Structure]:
    """The `#[repr(C)]` header as a ctypes structure, field by field from the Rust layout."""
    fields = []
    for f in SPEC["header"]["fields"]:
        t = _CTYPES[f["dtype"]]
        for n in reversed(f["shape"]):
            t = t * n
        fields.append((f["name"], t))
    type_name = SPEC["header_type_name"]

    class MessageHeader(ctypes.Structure):
        _fields_ = fields

        @classmethod
        def type_name(cls) -> str:
            # what iceoryx2 compares when a process opens the service (Rust's type name)
            return type_name

    assert ctypes.sizeof(MessageHeader) == SPEC["header"]["size"], "header size"
    for f in SPEC["header"]["fields"]:
        assert getattr(MessageHeader, f["name"]).offset == f["offset"], f["name"]
    return MessageHeader


MessageHeader = _header_class()


def _record_dtype(name: str) -> np.dtype:
    r = SPEC["records"][name]
    names, formats, offsets = [], [], []
    for f in r["fields"]:
        base = (
            _record_dtype(f["dtype"])
            if f["dtype"] in SPEC["records"]
            else np.dtype(_NUMPY[f["dtype"]])
        )
        names.append(f["name"])
        formats.append((base, tuple(f["shape"])) if f["shape"] else base)
        offsets.append(f["offset"])
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": r["size"]}
    )


#: numpy dtypes of the records (`FrameInfo`, `PersonRecord`, `PinholeCamera`, ...).
RECORDS: dict[str, np.dtype] = {name: _record_dtype(name) for name in SPEC["records"]}


def element_dtype(element: str) -> np.dtype:
    if element == "text":
        return np.dtype("<u1")
    if element in RECORDS:
        return RECORDS[element]
    return np.dtype(_NUMPY[element])


def fourcc(name: str) -> int:
    return int.from_bytes(name.encode("ascii"), "little")


def fourcc_name(value: int) -> str:
    return "".join(
        chr(c) if 0x21 <= c <= 0x7E else "?" for c in int(value).to_bytes(4, "little")
    )


@dataclass(frozen=True)
class Schema:
    """One message type: `FRAM` / `Frame`, its version and its arrays in payload order."""

    name: str
    title: str
    id: int
    version: int
    arrays: tuple[tuple[str, str], ...]

    @property
    def array_names(self) -> list[str]:
        return [a for a, _ in self.arrays]

    def dtype(self, array: str) -> np.dtype:
        return element_dtype(dict(self.arrays)[array])


SCHEMAS: dict[str, Schema] = {}
for _s in SPEC["schemas"]:
    _schema = Schema(
        _s["name"],
        _s["title"],
        _s["id"],
        _s["version"],
        tuple((a["name"], a["element"]) for a in _s["arrays"]),
    )
    assert _schema.id == fourcc(_schema.name)
    SCHEMAS[_schema.name] = _schema
    SCHEMAS[_schema.title] = _schema

Frame, People, Meshes, Contacts, Scene = (
    SCHEMAS[t] for t in ("Frame", "People", "Meshes", "Contacts", "Scene")
)


def schema_of(s: Schema | str) -> Schema:
    if isinstance(s, Schema):
        return s
    try:
        return SCHEMAS[s]
    except KeyError:
        raise ValueError(
            f"unknown message type `{s}`; choose from: Frame, People, Meshes, Contacts, Scene"
        ) from None


class ReadError(Exception):
    """Why a received message could not be read (the same cases and words as Rust's `ReadError`)."""


def wrong_schema(expected: str, found: str) -> ReadError:
    return ReadError(
        f"wrong schema: expected a {expected} message, got {found}; the output feeding this input "
        "produces another message type (run `troupe check` on the graph)"
    )


def wrong_version(schema: str, expected: int, found: int) -> ReadError:
    return ReadError(
        f"wrong version of {schema}: expected version {expected}, got {found}; rebuild all stages "
        "from the same Troupe version"
    )


def truncated(schema: str, what: str) -> ReadError:
    return ReadError(f"truncated {schema} message: {what}")


def malformed(schema: str, what: str) -> ReadError:
    return ReadError(f"malformed {schema} message: {what}")


def align_up(n: int) -> int:
    return (n + ARRAY_ALIGN - 1) // ARRAY_ALIGN * ARRAY_ALIGN


def layout(lens: list[int]) -> tuple[list[tuple[int, int]], int]:
    """Offsets and lengths of arrays of byte lengths `lens`, and the payload length they need."""
    out, end = [], 0
    for n in lens:
        start = align_up(end)
        out.append((start, n))
        end = start + n
    return out, end


def fill_header(
    header: Any, schema: Schema, ranges: list[tuple[int, int]], payload_len: int
) -> None:
    header.schema_id = schema.id
    header.schema_version = schema.version
    header.array_count = len(ranges)
    header.payload_len = payload_len
    for i in range(MAX_ARRAYS):
        off, n = ranges[i] if i < len(ranges) else (0, 0)
        header.arrays[i][0] = off
        header.arrays[i][1] = n


def as_bytes(value: Any, dtype: np.dtype) -> np.ndarray:
    """A message array given as numpy data, a record, bytes or text, as a flat byte view."""
    if isinstance(value, str):
        return np.frombuffer(value.encode("utf-8"), np.uint8)
    if isinstance(value, (bytes, bytearray, memoryview)):
        return np.frombuffer(value, np.uint8)
    a = np.asarray(value)
    if a.dtype != dtype:
        if a.dtype.names is not None or dtype.names is not None:
            raise TypeError(f"array of {a.dtype} where the message holds {dtype}")
        a = a.astype(dtype)
    a = np.ascontiguousarray(a)
    return a.reshape(-1).view(np.uint8)


def payload_view(address: int, length: int, writeable: bool) -> np.ndarray:
    """The payload at `address` as a flat `uint8` array over the shared memory (no copy)."""
    if length == 0:
        return np.zeros(0, np.uint8)
    buf = (ctypes.c_uint8 * length).from_address(address)
    a = np.frombuffer(buf, np.uint8)
    if not writeable:
        a.flags.writeable = False
    return a


def check_arrays(schema: Schema, header: Any, payload_len: int, payload_address: int) -> None:
    """Rust's `Arrays::check`: schema id, version, end-of-stream, array table and bounds."""
    n = schema.name
    if header.schema_id != schema.id:
        raise wrong_schema(n, fourcc_name(header.schema_id))
    if header.schema_version != schema.version:
        raise wrong_version(n, schema.version, header.schema_version)
    if header.flags & FLAG_END_OF_STREAM:
        raise malformed(n, "an end-of-stream marker carries no data")
    if header.array_count != len(schema.arrays):
        raise malformed(n, f"{header.array_count} arrays, expected {len(schema.arrays)}")
    if header.payload_len > payload_len:
        raise truncated(
            n, f"header says {header.payload_len} payload bytes, only {payload_len} arrived"
        )
    if payload_address % ARRAY_ALIGN:
        raise malformed(n, f"payload is not {ARRAY_ALIGN}-byte aligned")
    for i in range(len(schema.arrays)):
        off, length = header.arrays[i][0], header.arrays[i][1]
        if off % ARRAY_ALIGN:
            raise malformed(n, f"array {i} starts at unaligned offset {off}")
        if off + length > header.payload_len:
            raise truncated(
                n,
                f"array {i} ({length} bytes at offset {off}) runs past the "
                f"{header.payload_len}-byte payload",
            )


def decode_arrays(schema: Schema, header: Any, payload: np.ndarray) -> dict[str, np.ndarray]:
    """Each array of a checked message as a flat numpy array of its element type (no copy)."""
    out = {}
    for i, (name, element) in enumerate(schema.arrays):
        off, length = header.arrays[i][0], header.arrays[i][1]
        dt = element_dtype(element)
        if length % dt.itemsize:
            raise malformed(
                schema.name,
                f"array `{name}` has {length} bytes, not a multiple of its {dt.itemsize}-byte elements",
            )
        out[name] = payload[off : off + length].view(dt)
    return out


def write_arrays(
    schema: Schema, header: Any, payload: np.ndarray, arrays: Mapping[str, Any]
) -> None:
    """Lays `arrays` (by name; absent ones are empty) out in `payload`, zeroing every gap, and fills
    the header's table: what Rust's `write_message` does. One copy, into the shared memory."""
    unknown = set(arrays) - set(schema.array_names)
    if unknown:
        raise KeyError(
            f"{schema.title} has no array {sorted(unknown)}; its arrays: {schema.array_names}"
        )
    data = [
        as_bytes(arrays.get(name, np.zeros(0, element_dtype(e))), element_dtype(e))
        for name, e in schema.arrays
    ]
    ranges, end = layout([len(d) for d in data])
    if end > len(payload):
        raise ValueError(f"{end} payload bytes do not fit the {len(payload)} loaned")
    cursor = 0
    for (off, n), d in zip(ranges, data):
        payload[cursor:off] = 0
        payload[off : off + n] = d
        cursor = off + n
    payload[cursor:] = 0
    fill_header(header, schema, ranges, end)
