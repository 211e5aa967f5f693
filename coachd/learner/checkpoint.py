"""Atomic, pickle-free checkpoints: named numpy arrays plus a JSON header, in one .npz.

Written to a temporary file in the same folder, fsynced, then renamed over
the previous one (and the folder fsynced), so a crash at any instant leaves
either the old or the new checkpoint, never a torn one. Loading never
unpickles (``allow_pickle=False``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import struct
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from coachd.errors import NotRetriedError

log = logging.getLogger("coachd.learner")
FORMAT = "coachd-learner-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(NotRetriedError):
    """A checkpoint or journal is unreadable, of another format, inconsistent, or cannot
    be written (a full disk, a read-only folder): one line naming the file and why."""


def _oserror(path: Path, what: str, exc: OSError) -> CheckpointError:
    return CheckpointError(
        f"{path}: cannot {what}: {exc.strerror or exc} (nothing newer was published: "
        "every acknowledged update is in the files as they are)"
    )


def save_checkpoint(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Atomic write, 0600; an OSError becomes a :class:`CheckpointError` with the reason."""
    path = Path(path)
    try:
        _save(path, arrays, meta)
    except OSError as exc:
        raise _oserror(path, "write the checkpoint", exc) from None


def _save(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {**meta, "format": FORMAT, "format_version": FORMAT_VERSION}
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)  # 0600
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
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        why = str(exc) or type(exc).__name__
        if Path(path).is_file() and Path(path).stat().st_size == 0:
            why = "the file is empty"
        raise CheckpointError(f"{path}: not a readable checkpoint ({why})") from None
    raw = arrays.pop("__header__", None)
    if raw is None:
        raise CheckpointError(f"{path}: no header")
    try:
        header = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: header is not JSON ({exc})") from exc
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: header is not a JSON object")
    if header.get("format") != FORMAT or header.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format {header.get('format')!r} v{header.get('format_version')!r}, "
            f"expected {FORMAT!r} v{FORMAT_VERSION}"
        )
    return arrays, header


class CorrectionJournal:
    """Append-only log of COACH corrections between two checkpoints.

    A correction is written before it is published (whatever the daemon
    acknowledges survives a crash of the learner) and synced to disk while it
    travels (the learner handles the daemon's ack only after the sync:
    ``append(sync=False)``, publish, ``sync()``); rewriting the whole checkpoint
    takes milliseconds, appending one framed record and ``fdatasync`` ~0.1–1 ms.
    Frame: little-endian u32 length, u32 CRC-32, msgpack payload. A torn last
    frame (a crash mid-write) fails its length or CRC and is ignored.
    Every full checkpoint empties the journal.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
            os.fchmod(self._fd, 0o600)  # one written by an older version was 0644
        except OSError as exc:
            raise _oserror(self.path, "open the correction journal", exc) from None

    def append(self, record: dict[str, Any], *, sync: bool = True) -> None:
        """Append one record; ``sync=False`` leaves the ``fdatasync`` to :meth:`sync` (the
        frame is in the kernel's page cache: it survives the process, not the machine)."""
        payload = msgpack.packb(record, use_bin_type=True)
        frame = struct.pack("<II", len(payload), zlib.crc32(payload)) + payload
        end: int | None = None
        try:
            end = os.lseek(self._fd, 0, os.SEEK_END)
            written = os.write(self._fd, frame)
            if written != len(frame):
                raise OSError(28, "No space left on device (short write)")
            if sync:
                os.fdatasync(self._fd)
        except OSError as exc:
            if end is not None:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, end)  # no torn frame left behind
            raise _oserror(self.path, "append to the correction journal", exc) from None

    def sync(self) -> None:
        """Make what was appended durable on disk."""
        try:
            os.fdatasync(self._fd)
        except OSError as exc:
            raise _oserror(self.path, "sync the correction journal", exc) from None

    def clear(self) -> None:
        try:
            os.ftruncate(self._fd, 0)
            os.fdatasync(self._fd)
        except OSError as exc:
            raise _oserror(self.path, "empty the correction journal", exc) from None

    def close(self) -> None:
        os.close(self._fd)

    @staticmethod
    def read(path: Path) -> list[dict[str, Any]]:
        """The intact records; what follows the last intact frame is discarded, with a
        warning naming how much (a torn tail after a crash, or garbage)."""
        try:
            data = Path(path).read_bytes()
        except FileNotFoundError:
            return []
        except OSError as exc:
            raise _oserror(Path(path), "read the correction journal", exc) from None
        out, i = [], 0
        while i + 8 <= len(data):
            n, crc = struct.unpack_from("<II", data, i)
            payload = data[i + 8 : i + 8 + n]
            if len(payload) < n or zlib.crc32(payload) != crc:
                break  # torn tail
            try:
                record = msgpack.unpackb(payload, raw=False)
            except Exception:  # msgpack raises several types; a CRC collision on garbage
                break
            if not isinstance(record, dict):
                break
            out.append(record)
            i += 8 + n
        if i < len(data):
            log.warning(
                "%s: %d bytes after %d intact correction(s) discarded (a torn last write, "
                "or not a journal)",
                path,
                len(data) - i,
                len(out),
            )
        return out


def pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"shape": list(a.shape), "data": a.tobytes()}


def unpack_array(d: dict[str, Any]) -> np.ndarray:
    return np.frombuffer(d["data"], dtype="<f8").reshape(d["shape"]).copy()
