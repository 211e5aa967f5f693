"""Just enough of the Protocol Buffers wire format for FRI, written from the spec.

proto2 semantics: fields are (number, wire type) keys followed by a varint,
a fixed 64/32-bit value or a length-delimited payload. Repeated doubles may
come packed (one length-delimited field) or unpacked (one fixed64 per value);
the decoder takes both, the encoder writes them unpacked, as KUKA's client
does. Every malformation raises :class:`WireError` — never anything else.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

VARINT, FIXED64, LENGTH, FIXED32 = 0, 1, 2, 5
_DOUBLE = struct.Struct("<d")
MAX_VARINT_BYTES = 10


class WireError(ValueError):
    """The bytes are not a valid protobuf message of the expected shape."""


# -- encoding ----------------------------------------------------------------------


def varint(value: int) -> bytes:
    if value < 0:
        value += 1 << 64  # int32/int64 negatives: ten-byte two's complement
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def key(field: int, wire_type: int) -> bytes:
    return varint((field << 3) | wire_type)


def field_varint(field: int, value: int) -> bytes:
    return key(field, VARINT) + varint(int(value))


def field_bytes(field: int, payload: bytes) -> bytes:
    return key(field, LENGTH) + varint(len(payload)) + payload


def field_double(field: int, value: float) -> bytes:
    return key(field, FIXED64) + _DOUBLE.pack(value)


def repeated_double_unpacked(field: int, values: Iterable[float]) -> bytes:
    k = key(field, FIXED64)
    return b"".join(k + _DOUBLE.pack(float(v)) for v in values)


def repeated_double_packed(field: int, values: Iterable[float]) -> bytes:
    payload = b"".join(_DOUBLE.pack(float(v)) for v in values)
    return field_bytes(field, payload)


# -- decoding ----------------------------------------------------------------------


def read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    for i in range(MAX_VARINT_BYTES):
        if pos >= len(buf):
            raise WireError("truncated varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if i == MAX_VARINT_BYTES - 1:
            break
    raise WireError("varint longer than 10 bytes")


def parse(buf: bytes) -> dict[int, list[tuple[int, int | bytes]]]:
    """Fields of one message: number → [(wire type, value)] in order of appearance."""
    fields: dict[int, list[tuple[int, int | bytes]]] = {}
    pos, end = 0, len(buf)
    while pos < end:
        tag, pos = read_varint(buf, pos)
        number, wire_type = tag >> 3, tag & 7
        if number == 0:
            raise WireError("field number 0")
        value: int | bytes
        if wire_type == VARINT:
            value, pos = read_varint(buf, pos)
        elif wire_type == FIXED64:
            if pos + 8 > end:
                raise WireError("truncated 64-bit field")
            value, pos = buf[pos : pos + 8], pos + 8
        elif wire_type == LENGTH:
            length, pos = read_varint(buf, pos)
            if pos + length > end:
                raise WireError(f"field {number}: length {length} runs past the message")
            value, pos = buf[pos : pos + length], pos + length
        elif wire_type == FIXED32:
            if pos + 4 > end:
                raise WireError("truncated 32-bit field")
            value, pos = buf[pos : pos + 4], pos + 4
        else:
            raise WireError(f"field {number}: unsupported wire type {wire_type}")
        fields.setdefault(number, []).append((wire_type, value))
    return fields


def get_varint(fields: dict, number: int, *, required: bool = False, what: str = "") -> int | None:
    items = fields.get(number)
    if not items:
        if required:
            raise WireError(f"{what}: required field {number} missing")
        return None
    wire_type, value = items[-1]  # proto2: the last occurrence wins
    if wire_type != VARINT:
        raise WireError(f"{what}: field {number} should be a varint")
    return int(value)  # type: ignore[arg-type]


def get_int32(fields: dict, number: int, **kw: object) -> int | None:
    v = get_varint(fields, number, **kw)  # type: ignore[arg-type]
    if v is None:
        return None
    v &= (1 << 64) - 1
    return v - (1 << 64) if v >= 1 << 63 else v


def get_message(
    fields: dict, number: int, *, required: bool = False, what: str = ""
) -> dict | None:
    items = fields.get(number)
    if not items:
        if required:
            raise WireError(f"{what}: required submessage {number} missing")
        return None
    wire_type, value = items[-1]
    if wire_type != LENGTH:
        raise WireError(f"{what}: field {number} should be a submessage")
    return parse(value)  # type: ignore[arg-type]


def get_repeated_double(fields: dict, number: int, what: str = "") -> list[float]:
    out: list[float] = []
    for wire_type, value in fields.get(number, ()):
        if wire_type == FIXED64:
            out.append(_DOUBLE.unpack(value)[0])  # type: ignore[arg-type]
        elif wire_type == LENGTH:  # packed
            data: bytes = value  # type: ignore[assignment]
            if len(data) % 8:
                raise WireError(f"{what}: packed doubles of {len(data)} bytes")
            out.extend(v[0] for v in struct.iter_unpack("<d", data))
        else:
            raise WireError(f"{what}: field {number} should hold doubles")
    return out


def get_repeated_varint(fields: dict, number: int, what: str = "") -> list[int]:
    out: list[int] = []
    for wire_type, value in fields.get(number, ()):
        if wire_type == VARINT:
            out.append(int(value))  # type: ignore[arg-type]
        elif wire_type == LENGTH:
            data: bytes = value  # type: ignore[assignment]
            pos = 0
            while pos < len(data):
                v, pos = read_varint(data, pos)
                out.append(v)
        else:
            raise WireError(f"{what}: field {number} should hold varints")
    return out
