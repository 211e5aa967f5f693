"""Atomic, pickle-free checkpoints: named numpy arrays plus a JSON header, in one .npz.

Written to a temporary file in the same folder, fsynced, then renamed over
the previous one (and the folder fsynced), so a crash at any instant leaves
either the old or the new checkpoint, never a torn one. Loading never
unpickles (``allow_pickle=False``).
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from coachd.errors import CoachdError

FORMAT = "coachd-learner-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(CoachdError):
    """A checkpoint file is unreadable, of another format, or inconsistent."""


def save_checkpoint(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {**meta, "format": FORMAT, "format_version": FORMAT_VERSION}
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def load_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path}: not a readable checkpoint ({exc})") from exc
    raw = arrays.pop("__header__", None)
    if raw is None:
        raise CheckpointError(f"{path}: no header")
    try:
        header = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: header is not JSON ({exc})") from exc
    if header.get("format") != FORMAT or header.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format {header.get('format')!r} v{header.get('format_version')!r}, "
            f"expected {FORMAT!r} v{FORMAT_VERSION}"
        )
    return arrays, header


class CorrectionJournal:
    """Append-only log of COACH corrections between two checkpoints.

    A correction must be durable before it is published (whatever the daemon
    acknowledges survives a crash), and rewriting the whole checkpoint takes
    milliseconds; appending one framed record and ``fdatasync`` takes ~0.1 ms.
    Frame: little-endian u32 length, u32 CRC-32, msgpack payload. A torn last
    frame (a crash mid-write) fails its length or CRC and is ignored.
    Every full checkpoint empties the journal.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def append(self, record: dict[str, Any]) -> None:
        payload = msgpack.packb(record, use_bin_type=True)
        os.write(self._fd, struct.pack("<II", len(payload), zlib.crc32(payload)) + payload)
        os.fdatasync(self._fd)

    def clear(self) -> None:
        os.ftruncate(self._fd, 0)
        os.fdatasync(self._fd)

    def close(self) -> None:
        os.close(self._fd)

    @staticmethod
    def read(path: Path) -> list[dict[str, Any]]:
        try:
            data = Path(path).read_bytes()
        except FileNotFoundError:
            return []
        out, i = [], 0
        while i + 8 <= len(data):
            n, crc = struct.unpack_from("<II", data, i)
            payload = data[i + 8 : i + 8 + n]
            if len(payload) < n or zlib.crc32(payload) != crc:
                break  # torn tail
            out.append(msgpack.unpackb(payload, raw=False))
            i += 8 + n
        return out


def pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"shape": list(a.shape), "data": a.tobytes()}


def unpack_array(d: dict[str, Any]) -> np.ndarray:
    return np.frombuffer(d["data"], dtype="<f8").reshape(d["shape"]).copy()
