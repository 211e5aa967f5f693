"""The wire encoding: a typed field schema, and msgpack envelopes built from it.

Language-neutral on purpose (docs/protocol.md is generated from these
schemas): every message is one msgpack map

    {"kind": str, "version": int, "sender": str, "seq": int, "stamp": float, "body": map}

``stamp`` is the sender's wall clock (Unix seconds) when it sent the message.
Arrays inside a body are maps ``{"dtype": "<f8", "shape": [..], "data": bin}``
— little-endian, C order. Never pickle: nothing here executes what it reads.

Each field declares its type, range and shape; shape entries name a
dimension of the running set-up (``n_joints``, ``n_task``, ``n_dims``,
``n_basis``) or ``"n"`` for a free length bounded by ``max_len``. Decoding
checks all of it and raises :class:`BusMessageError` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from coachd.errors import CoachdError

DTYPES = {"<f8": np.float64, "<i8": np.int64, "|i1": np.int8, "|b1": np.bool_}


class BusMessageError(CoachdError):
    """A message on the bus was malformed, of the wrong version, or out of range."""


@dataclass(frozen=True)
class Dims:
    """Sizes of the running set-up, which decoders check array shapes against."""

    n_joints: int
    n_task: int
    n_dims: int  # primitive output dimensions (n_joints or n_task)
    n_basis: int
    max_samples: int = 100_000  # longest roll-out record accepted

    def size(self, name: str | int) -> int | None:
        if isinstance(name, int):
            return name
        if name == "n":
            return None
        return int(getattr(self, name))


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # int | float | bool | str | array | floats (str → float map) | strs (list)
    doc: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    dtype: str = "<f8"
    shape: tuple[str | int, ...] = ()
    max_len: int = 256  # strings: characters; arrays: elements along a free axis; maps/lists

    def describe(self) -> str:
        if self.type == "array":
            return f"array {self.dtype} [{', '.join(str(s) for s in self.shape)}]"
        if self.choices:
            return "str, one of " + ", ".join(f"`{c}`" for c in self.choices)
        rng = ""
        if self.low is not None or self.high is not None:
            lo = "−∞" if self.low is None else f"{self.low:g}"
            hi = "∞" if self.high is None else f"{self.high:g}"
            rng = f" in [{lo}, {hi}]"
        return f"{self.type}{rng}"


M = TypeVar("M", bound="Message")


@dataclass(frozen=True)
class Message:
    """Base of every bus message; subclasses declare KIND, VERSION and FIELDS."""

    KIND: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    FIELDS: ClassVar[tuple[Field, ...]] = ()
    MAX_BYTES: ClassVar[int] = 64 * 1024
    DOC: ClassVar[str] = ""

    # filled on decode (sender's envelope); ignored on encode
    sender: str = field(default="", kw_only=True, compare=False)
    seq: int = field(default=0, kw_only=True, compare=False)
    stamp: float = field(default=0.0, kw_only=True, compare=False)

    def body(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in self.FIELDS:
            v = getattr(self, f.name)
            if f.type == "array":
                a = np.ascontiguousarray(v, dtype=DTYPES[f.dtype])
                out[f.name] = {"dtype": f.dtype, "shape": list(a.shape), "data": a.tobytes()}
            elif f.type == "floats":
                out[f.name] = {str(k): float(x) for k, x in v.items()}
            elif f.type == "strs":
                out[f.name] = [str(x) for x in v]
            elif f.type == "float":
                out[f.name] = float(v)
            elif f.type == "int":
                out[f.name] = int(v)
            elif f.type == "bool":
                out[f.name] = bool(v)
            else:
                out[f.name] = str(v)
        return out


def encode(msg: Message, sender: str, seq: int, stamp: float) -> bytes:
    envelope = {
        "kind": msg.KIND,
        "version": msg.VERSION,
        "sender": sender,
        "seq": seq,
        "stamp": stamp,
        "body": msg.body(),
    }
    return msgpack.packb(envelope, use_bin_type=True)


def decode(cls: type[M], payload: bytes, dims: Dims) -> M:
    """Decode and validate one message of type ``cls``; raise BusMessageError with the reason."""
    kind = cls.KIND
    if len(payload) > cls.MAX_BYTES:
        raise BusMessageError(f"{kind}: {len(payload)} bytes, more than {cls.MAX_BYTES}")
    try:
        env = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=cls.MAX_BYTES)
    except Exception as exc:  # msgpack raises several unrelated types
        raise BusMessageError(f"{kind}: not a msgpack message ({type(exc).__name__})") from None
    if not isinstance(env, dict):
        raise BusMessageError(f"{kind}: envelope is not a map")
    missing = {"kind", "version", "sender", "seq", "stamp", "body"} - set(env)
    if missing:
        raise BusMessageError(f"{kind}: envelope lacks {sorted(missing)}")
    if env["kind"] != kind:
        raise BusMessageError(f"{kind}: message says it is {env['kind']!r}")
    if env["version"] != cls.VERSION:
        raise BusMessageError(
            f"{kind}: schema version {env['version']!r}, this build speaks {cls.VERSION}"
        )
    sender, seq, stamp = env["sender"], env["seq"], env["stamp"]
    if not isinstance(sender, str) or not 0 < len(sender) <= 128:
        raise BusMessageError(f"{kind}: sender must be a string of 1–128 characters")
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        raise BusMessageError(f"{kind}: seq must be an integer >= 0")
    if not isinstance(stamp, (int, float)) or not math.isfinite(stamp):
        raise BusMessageError(f"{kind}: stamp must be a finite number")
    body = env["body"]
    if not isinstance(body, dict):
        raise BusMessageError(f"{kind}: body is not a map")
    unknown = sorted(set(body) - {f.name for f in cls.FIELDS})
    if unknown:
        raise BusMessageError(f"{kind}: unknown field(s) {unknown}")
    values = {f.name: _field(kind, f, body, dims) for f in cls.FIELDS}
    msg = cls(**values, sender=sender, seq=seq, stamp=float(stamp))
    check = getattr(msg, "validate", None)
    if check is not None:
        check(dims)
    return msg


def _field(kind: str, f: Field, body: Mapping[str, Any], dims: Dims) -> Any:
    where = f"{kind}.{f.name}"
    if f.name not in body:
        raise BusMessageError(f"{where}: missing")
    v = body[f.name]
    if f.type == "array":
        return _array(where, f, v, dims)
    if f.type == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise BusMessageError(f"{where}: expected an integer, got {type(v).__name__}")
        _range(where, f, v)
        return v
    if f.type == "float":
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise BusMessageError(f"{where}: expected a number, got {type(v).__name__}")
        if not math.isfinite(v):
            raise BusMessageError(f"{where}: not finite ({v})")
        _range(where, f, v)
        return float(v)
    if f.type == "bool":
        if not isinstance(v, bool):
            raise BusMessageError(f"{where}: expected true/false, got {type(v).__name__}")
        return v
    if f.type == "str":
        if not isinstance(v, str) or len(v) > f.max_len:
            raise BusMessageError(f"{where}: expected a string of at most {f.max_len} characters")
        if f.choices is not None and v not in f.choices:
            raise BusMessageError(f"{where}: {v!r} is not one of {list(f.choices)}")
        return v
    if f.type == "floats":
        if not isinstance(v, dict) or len(v) > f.max_len:
            raise BusMessageError(f"{where}: expected a map of at most {f.max_len} numbers")
        out = {}
        for k, x in v.items():
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
                raise BusMessageError(f"{where}[{k!r}]: expected a finite number")
            out[str(k)[:64]] = float(x)
        return out
    if f.type == "strs":
        if not isinstance(v, list) or len(v) > f.max_len:
            raise BusMessageError(f"{where}: expected a list of at most {f.max_len} strings")
        if not all(isinstance(x, str) and len(x) <= 512 for x in v):
            raise BusMessageError(f"{where}: every entry must be a string of <= 512 characters")
        return tuple(v)
    raise AssertionError(f"unknown field type {f.type}")


def _range(where: str, f: Field, v: float) -> None:
    if (f.low is not None and v < f.low) or (f.high is not None and v > f.high):
        raise BusMessageError(f"{where}: {v} outside [{f.low}, {f.high}]")


def _array(where: str, f: Field, v: Any, dims: Dims) -> np.ndarray:
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
        raise BusMessageError(f"{where}: expected an array map {{dtype, shape, data}}")
    if v["dtype"] != f.dtype:
        raise BusMessageError(f"{where}: dtype {v['dtype']!r}, expected {f.dtype!r}")
    shape = v["shape"]
    if (
        not isinstance(shape, list)
        or len(shape) != len(f.shape)
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)
    ):
        raise BusMessageError(f"{where}: shape must be {len(f.shape)} non-negative integers")
    for got, want in zip(shape, f.shape, strict=True):
        size = dims.size(want)
        limit = dims.max_samples if want == "n" else size
        if (size is not None and got != size) or (limit is not None and got > limit):
            pretty = [dims.size(s) if dims.size(s) is not None else s for s in f.shape]
            raise BusMessageError(f"{where}: shape {shape}, expected {pretty}")
    data = v["data"]
    dtype = np.dtype(DTYPES[f.dtype])
    if not isinstance(data, bytes) or len(data) != int(np.prod(shape)) * dtype.itemsize:
        raise BusMessageError(f"{where}: data length does not match shape {shape}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise BusMessageError(f"{where}: contains NaN or Inf")
    if f.low is not None and arr.size and arr.min() < f.low:
        raise BusMessageError(f"{where}: value {arr.min()} below {f.low}")
    if f.high is not None and arr.size and arr.max() > f.high:
        raise BusMessageError(f"{where}: value {arr.max()} above {f.high}")
    return arr
