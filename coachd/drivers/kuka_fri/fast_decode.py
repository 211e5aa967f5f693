"""The driver's monitoring decoder: only what the control cycle uses, into reused buffers.

A monitoring message carries four joint vectors, drive states, torques and
more; the cycle needs the header, the session state and quality, the
receive multiplier and send period, safety state and operation mode, the
measured joint position, the robot's time stamp and the IPO data. Every
top-level field is walked (so a malformed length anywhere is still
rejected), but the submessages the cycle does not use (robot info's joint
lists, torques, transformations, IO) are skipped unread.

Joint vectors come from KUKA's controller as unpacked doubles, ``n`` times
``0x09`` + 8 bytes: one precompiled ``struct`` unpacks them at once; any
other legal encoding (packed, mixed) takes the general path.

**Layouts.** Within a session state the robot sends the same message every
cycle but for the sequence counters, the time stamp and the joint values.
After a message is decoded in full, its *layout* is kept: every byte the
walk above based a decision on (field keys, lengths, every varint it read,
the joint vectors' key bytes) must keep its value, and the four counter and
time-stamp varints their length (the continuation bit of each byte). A
message of the same length whose bytes agree with a kept layout under that
mask — one big-integer AND and compare — would take the very same path
through the walk, so only the counters, the time stamp and the joints are
read from it (and the CRC-32 checked, for 2.7); anything else is decoded in
full and becomes the newest of at most :data:`MAX_LAYOUTS` kept layouts.

**Compiled.** With ``compiled=True`` the layout check and read run in C++
(``coachd_native._fri.MonitoringReader``, one call, no Python object): the
layouts are learned here exactly as above and handed over; the full decode
stays this module's. The datagram is received straight into the decoder's own
buffer (:attr:`MonitoringDecoder.rx`, :meth:`~MonitoringDecoder.decode_received`).
Both give identical values and rejections (a test holds them to it).

Nothing of the result is valid after the next :meth:`MonitoringDecoder.decode`
call; a message is decoded completely (and checked) before anything of it is
written to the shared result, so a rejected datagram never leaves a mix of
two messages behind.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from coachd.drivers.kuka_fri import wire
from coachd.drivers.kuka_fri.messages import (
    MAX_DATAGRAM,
    MONITORING_ID,
    ClientCommandMode,
    FriDecodeError,
    FriVersion,
    FriWrongMessageId,
    Monitoring,
    OperationMode,
    OverlayType,
    Quality,
    SafetyState,
    SessionState,
    unframe,
)
from coachd.drivers.kuka_fri.wire import WireError

# (wire type, start or varint value, end[, the varint value's start])
Span = tuple[int, ...]
MAX_LAYOUTS = 8  # a session has a handful (state × quality × time-stamp length)

_SESSION = tuple(SessionState)
_QUALITY = tuple(Quality)
_SAFETY = tuple(SafetyState)
_OPERATION = tuple(OperationMode)
_COMMAND_MODE = tuple(ClientCommandMode)
_OVERLAY = tuple(OverlayType)
_CRC = struct.Struct("<I")


def _varint(buf: bytes, pos: int, end: int) -> tuple[int, int]:
    if pos >= end:
        raise FriDecodeError("truncated varint")
    b = buf[pos]
    if b < 0x80:
        return b, pos + 1
    result, shift = b & 0x7F, 7
    for i in range(pos + 1, min(pos + wire.MAX_VARINT_BYTES, end)):
        b = buf[i]
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, i + 1
        shift += 7
    raise FriDecodeError("truncated or over-long varint")


def _scan(buf: bytes, pos: int, end: int, out: dict[int, Span], mask: bytearray | None) -> None:
    """The fields of ``buf[pos:end]``: number → the last occurrence's span (proto2).

    With ``mask``, every byte the walk decides on is marked 0xFF in it (keys,
    lengths, varint values).
    """
    out.clear()
    while pos < end:
        start = pos
        tag, pos = _varint(buf, pos, end)
        number, wire_type = tag >> 3, tag & 7
        if number == 0:
            raise FriDecodeError("field number 0")
        if wire_type == 2:
            length, pos = _varint(buf, pos, end)
            stop = pos + length
            if stop > end:
                raise FriDecodeError(f"field {number}: length {length} runs past the message")
            out[number] = (2, pos, stop)
            if mask is not None:
                mask[start:pos] = b"\xff" * (pos - start)
            pos = stop
            continue
        if wire_type == 0:
            at = pos
            value, pos = _varint(buf, pos, end)
            out[number] = (0, value, pos, at)
        elif wire_type == 1:
            if pos + 8 > end:
                raise FriDecodeError("truncated 64-bit field")
            out[number] = (1, pos, pos + 8)
            pos += 8
        elif wire_type == 5:
            if pos + 4 > end:
                raise FriDecodeError("truncated 32-bit field")
            out[number] = (5, pos, pos + 4)
            pos += 4
        else:
            raise FriDecodeError(f"field {number}: unsupported wire type {wire_type}")
        if mask is not None:  # the key, and a varint's value (fixed values are data)
            stop = pos if wire_type == 0 else pos - (8 if wire_type == 1 else 4)
            mask[start:stop] = b"\xff" * (stop - start)


def _varint_field(fields: dict[int, Span], number: int, what: str) -> int | None:
    span = fields.get(number)
    if span is None:
        return None
    if span[0] != 0:
        raise FriDecodeError(f"{what}: field {number} should be a varint")
    return span[1]


def _required(fields: dict[int, Span], number: int, what: str) -> int:
    value = _varint_field(fields, number, what)
    if value is None:
        raise FriDecodeError(f"{what}: required field {number} missing")
    return value


def _message(fields: dict[int, Span], number: int, what: str) -> Span | None:
    span = fields.get(number)
    if span is not None and span[0] != 2:
        raise FriDecodeError(f"{what}: field {number} should be a submessage")
    return span


def _enum(table: tuple, value: int | None, what: str):
    if value is None:
        return None
    if value >= len(table):
        raise FriDecodeError(f"{what}: {value} is out of range")
    return table[value]


def _varint_at(buf: bytes, start: int, stop: int) -> int:
    """A varint whose length the layout fixed (its continuation bits already checked)."""
    value, shift = 0, 0
    for i in range(start, stop):
        value |= (buf[i] & 0x7F) << shift
        shift += 7
    return value


@dataclass(frozen=True)
class Layout:
    """One kept message shape: what must agree, where the changing values are."""

    id: int  # its name in the compiled reader
    length: int
    mask: int  # bits of the datagram that must agree (little-endian integer)
    expected: int
    sequence: tuple[int, int]  # (start, stop) of the varints read from each message
    reflected: tuple[int, int]
    timestamp: tuple[int, int, int, int] | None  # sec start, stop, nanosec start, stop
    measured: int | None  # start of the unpacked doubles (the first key byte)
    ipo: int | None
    constants: tuple  # the fields fixed by the mask, in the order of Monitoring's setters


def compiled_reader_available() -> bool:
    try:
        from coachd_native import _fri  # noqa: F401
    except ImportError:
        return False
    return True


class MonitoringDecoder:
    """Decode monitoring messages of one robot (``n_joints``, ``version``) in place."""

    def __init__(self, n_joints: int, version: FriVersion, *, compiled: bool = False):
        self.n_joints = n_joints
        self.version = version
        self.compiled = compiled
        self.rx = bytearray(MAX_DATAGRAM + 64)  # receive into this: decode_received(n)
        self._rx_view = memoryview(self.rx)
        self._next_id = 0
        self._by_id: dict[int, Layout] = {}
        self._unpacked = struct.Struct("<" + "Bd" * n_joints)
        self._values = struct.Struct("<" + "xd" * n_joints)  # the key bytes are the layout's
        self._keys = (0x09,) * n_joints
        self._measured = np.zeros(n_joints)
        self._ipo = np.zeros(n_joints)
        self._measured_scratch = np.zeros(n_joints)
        self._ipo_scratch = np.zeros(n_joints)
        self._top: dict[int, Span] = {}
        self._sub: dict[int, Span] = {}
        self._layouts: dict[int, list[Layout]] = {}  # by datagram length, newest first
        self._kept: list[Layout] = []  # oldest first
        self._last: Layout | None = None  # the layout self.message was last filled from
        self.fast = 0  # messages decoded by a kept layout
        self.full = 0  # ... and in full
        self.message = Monitoring(0)
        self._native = None
        if compiled:
            from coachd_native import _fri

            self._counters = np.zeros(4, dtype=np.uint64)
            self._native = _fri.MonitoringReader(
                np.frombuffer(self.rx, dtype=np.uint8),
                self._measured,
                self._ipo,
                self._counters,
                n_joints,
                version.framed,
            )
            self._native_errors = {
                _fri.CRC_MISMATCH: "FRI 2.7 CRC-32 mismatch",
                _fri.MEASURED_NOT_FINITE: "measured joint position: NaN or Inf",
                _fri.IPO_NOT_FINITE: "ipo joint position: NaN or Inf",
            }

    @property
    def layout_id(self) -> int:
        """The kept layout the last message was read by or learned as (-1: none)."""
        return -1 if self._last is None else self._last.id

    def decode_received(self, n: int) -> Monitoring:
        """The message received into :attr:`rx` (its first ``n`` bytes)."""
        native = self._native
        if native is None:
            return self.decode(self._rx_view[:n])
        k = native.read(n)
        if k >= 0:
            layout = self._by_id[k]
            c = self._counters
            stamp = None
            if layout.timestamp is not None:
                stamp = (int(c[2]), int(c[3]))
            return self._publish(layout, int(c[0]), int(c[1]), stamp)
        if k != -1:  # the layout fitted, a check failed
            raise FriDecodeError(self._native_errors[k])
        return self._decode_full(self._rx_view[:n])

    def decode(self, data: bytes | bytearray | memoryview) -> Monitoring:
        """The message in ``data``; raises :class:`FriDecodeError` (or its wrong-id subclass)."""
        if self._native is not None:
            n = len(data)
            if n > len(self.rx):
                raise FriDecodeError(f"{n} bytes: longer than any FRI datagram")
            self._rx_view[:n] = data
            return self.decode_received(n)
        layouts = self._layouts.get(len(data))
        if layouts is not None:
            bits = int.from_bytes(data, "little")
            for layout in layouts:
                if bits & layout.mask == layout.expected:
                    return self._by_layout(data, layout)
        return self._decode_full(data)

    def _by_layout(self, data: bytes | bytearray | memoryview, layout: Layout) -> Monitoring:
        if self.version.framed:
            n = layout.length
            if _CRC.unpack_from(data, n - 4)[0] != zlib.crc32(data[4 : n - 4]):
                raise FriDecodeError("FRI 2.7 CRC-32 mismatch")
        measured = ipo = None
        if layout.measured is not None:
            measured = self._values.unpack_from(data, layout.measured)
            total = sum(measured)
            if total - total != 0.0:  # NaN or Inf somewhere (a finite sum cancels)
                raise FriDecodeError("measured joint position: NaN or Inf")
        if layout.ipo is not None:
            ipo = self._values.unpack_from(data, layout.ipo)
            total = sum(ipo)
            if total - total != 0.0:
                raise FriDecodeError("ipo joint position: NaN or Inf")
        if measured is not None:
            self._measured[:] = measured
        if ipo is not None:
            self._ipo[:] = ipo
        stamp = layout.timestamp
        return self._publish(
            layout,
            _varint_at(data, *layout.sequence) & 0xFFFFFFFF,
            _varint_at(data, *layout.reflected) & 0xFFFFFFFF,
            None
            if stamp is None
            else (_varint_at(data, stamp[0], stamp[1]), _varint_at(data, stamp[2], stamp[3])),
        )

    def _publish(
        self, layout: Layout, sequence: int, reflected: int, stamp: tuple[int, int] | None
    ) -> Monitoring:
        """The message read by ``layout`` (its joints already in the decoder's buffers)."""
        msg = self.message
        if self._last is not layout:
            self._last = layout
            (
                msg.session_state,
                msg.quality,
                msg.send_period_ms,
                msg.receive_multiplier,
                msg.safety_state,
                msg.operation_mode,
                msg.client_command_mode,
                msg.overlay_type,
            ) = layout.constants
            msg.measured_q = None if layout.measured is None else self._measured
            msg.ipo_q = None if layout.ipo is None else self._ipo
        msg.sequence = sequence
        msg.reflected = reflected
        msg.timestamp = stamp
        self.fast += 1
        return msg

    def _decode_full(self, data: bytes | bytearray | memoryview) -> Monitoring:
        buf = unframe(data, self.version)
        mask = bytearray(len(buf))
        learnable = True
        top, sub = self._top, self._sub
        _scan(buf, 0, len(buf), top, mask)
        head = _message(top, 1, "header")
        if head is None:
            raise FriDecodeError("header: required submessage 1 missing")
        _scan(buf, head[1], head[2], sub, mask)
        mid = _required(sub, 1, "header")
        sequence = _required(sub, 2, "header") & 0xFFFFFFFF
        reflected = _required(sub, 3, "header") & 0xFFFFFFFF
        if mid != MONITORING_ID:
            raise FriWrongMessageId(f"message id 0x{mid:x}, expected 0x{MONITORING_ID:x}")
        at_sequence, at_reflected = sub[2][3:1:-1], sub[3][3:1:-1]

        span = _message(top, 4, "connectionInfo")
        session_state, quality = SessionState.IDLE, Quality.POOR
        send_period = multiplier = None
        if span is not None:
            _scan(buf, span[1], span[2], sub, mask)
            session_state = _enum(_SESSION, _required(sub, 1, "connectionInfo"), "sessionState")
            quality = _enum(_QUALITY, _required(sub, 2, "connectionInfo"), "quality")
            send_period = _varint_field(sub, 3, "sendPeriod")
            multiplier = _varint_field(sub, 4, "receiveMultiplier")

        safety = operation = None
        span = _message(top, 2, "robotInfo")
        if span is not None:
            _scan(buf, span[1], span[2], sub, mask)
            safety = _enum(_SAFETY, _varint_field(sub, 2, "safetyState"), "safetyState")
            operation = _enum(_OPERATION, _varint_field(sub, 6, "operationMode"), "operationMode")

        measured = timestamp = None
        at_measured = at_ipo = at_stamp = None
        span = _message(top, 3, "monitorData")
        if span is not None:
            _scan(buf, span[1], span[2], sub, mask)
            joints = _message(sub, 1, "measuredJointPosition")
            stamp = _message(sub, 15, "timestamp")
            if joints is not None:
                measured = self._joints(buf, joints, self._measured_scratch, "measured")
                at_measured = self._key_bytes(buf, joints, mask)
                learnable = learnable and at_measured is not None
            if stamp is not None:
                _scan(buf, stamp[1], stamp[2], sub, mask)
                timestamp = (_required(sub, 1, "timestamp"), _required(sub, 2, "timestamp"))
                at_stamp = sub[1][3:1:-1] + sub[2][3:1:-1]

        ipo = command_mode = overlay = None
        span = _message(top, 5, "ipoData")
        if span is not None:
            _scan(buf, span[1], span[2], sub, mask)
            command_mode = _enum(
                _COMMAND_MODE, _varint_field(sub, 10, "clientCommandMode"), "clientCommandMode"
            )
            overlay = _enum(_OVERLAY, _varint_field(sub, 11, "overlayType"), "overlayType")
            joints = _message(sub, 1, "ipo jointPosition")
            if joints is not None:
                ipo = self._joints(buf, joints, self._ipo_scratch, "ipo")
                at_ipo = self._key_bytes(buf, joints, mask)
                learnable = learnable and at_ipo is not None

        # everything checked: only now publish it
        msg = self.message
        msg.sequence, msg.reflected = sequence, reflected
        msg.session_state, msg.quality = session_state, quality
        msg.send_period_ms, msg.receive_multiplier = send_period, multiplier
        msg.safety_state, msg.operation_mode = safety, operation
        msg.client_command_mode, msg.overlay_type = command_mode, overlay
        msg.timestamp = timestamp
        if measured is not None:
            self._measured[:] = measured
            msg.measured_q = self._measured
        else:
            msg.measured_q = None
        if ipo is not None:
            self._ipo[:] = ipo
            msg.ipo_q = self._ipo
        else:
            msg.ipo_q = None
        self.full += 1
        self._last = None
        if learnable:
            varints = (at_sequence, at_reflected) + ((at_stamp,) if at_stamp else ())
            self._keep(data, mask, varints, at_measured, at_ipo)
        return msg

    def _key_bytes(self, buf: bytes, span: Span, mask: bytearray) -> int | None:
        """Mark the key bytes of KUKA's unpacked joint encoding; None for any other one."""
        start, stop = span[1], span[2]
        if stop - start != 9 * self.n_joints or any(buf[k] != 0x09 for k in range(start, stop, 9)):
            return None
        for k in range(start, stop, 9):
            mask[k] = 0xFF
        return start

    def _keep(
        self,
        data: bytes | bytearray | memoryview,
        mask: bytearray,
        varints: tuple[tuple[int, ...], ...],
        measured: int | None,
        ipo: int | None,
    ) -> None:
        """Keep this message's layout: the counter and time-stamp varints keep only their
        continuation bits (so their length), everything else the walk read keeps its bytes."""
        offset = 4 if self.version.framed else 0  # 2.7: behind the length, before the CRC
        for span in varints:
            for start, stop in zip(span[0::2], span[1::2], strict=True):
                mask[start:stop] = b"\x80" * (stop - start)
        full = bytearray(len(data))
        if offset:
            full[:4] = b"\xff\xff\xff\xff"
        full[offset : offset + len(mask)] = mask
        bits = int.from_bytes(full, "little")

        def shifted(span: tuple[int, ...]) -> tuple[int, int]:
            return span[0] + offset, span[1] + offset

        msg = self.message
        layout = Layout(
            id=self._next_id,
            length=len(data),
            mask=bits,
            expected=int.from_bytes(data, "little") & bits,
            sequence=shifted(varints[0]),
            reflected=shifted(varints[1]),
            timestamp=(
                shifted(varints[2][:2]) + shifted(varints[2][2:]) if len(varints) > 2 else None
            ),
            measured=None if measured is None else measured + offset,
            ipo=None if ipo is None else ipo + offset,
            constants=(
                msg.session_state,
                msg.quality,
                msg.send_period_ms,
                msg.receive_multiplier,
                msg.safety_state,
                msg.operation_mode,
                msg.client_command_mode,
                msg.overlay_type,
            ),
        )
        self._next_id += 1
        if len(self._kept) >= MAX_LAYOUTS:
            old = self._kept.pop(0)
            same = self._layouts[old.length]
            same.remove(old)
            if not same:
                del self._layouts[old.length]
            del self._by_id[old.id]
            if self._native is not None:
                self._native.remove(old.id)
        self._kept.append(layout)
        self._layouts.setdefault(layout.length, []).insert(0, layout)
        self._by_id[layout.id] = layout
        self._last = layout
        if self._native is not None:
            stamp = layout.timestamp or (-1, -1, -1, -1)
            self._native.add(
                layout.id,
                bytes(full),
                layout.expected.to_bytes(len(data), "little"),
                (*layout.sequence, *layout.reflected, *stamp),
                -1 if layout.measured is None else layout.measured,
                -1 if layout.ipo is None else layout.ipo,
            )

    def _joints(self, buf: bytes, span: Span, out: np.ndarray, what: str) -> np.ndarray:
        n = self.n_joints
        start, stop = span[1], span[2]
        if stop - start == 9 * n:  # KUKA's encoding: unpacked, one key byte per double
            items = self._unpacked.unpack_from(buf, start)
            if items[0::2] == self._keys:
                values = items[1::2]
                total = sum(values)
                if total - total != 0.0:  # NaN or Inf somewhere (a finite sum cancels)
                    raise FriDecodeError(f"{what} joint position: NaN or Inf")
                out[:] = values
                return out
        try:
            values = wire.get_repeated_double(wire.parse(buf[start:stop]), 1, what)
        except WireError as exc:
            raise FriDecodeError(str(exc)) from None
        if len(values) != n:
            raise FriDecodeError(
                f"{what} joint position: {len(values)} values for a robot of {n} joints"
            )
        out[:] = values
        if not np.all(np.isfinite(out)):
            raise FriDecodeError(f"{what} joint position: NaN or Inf")
        return out
