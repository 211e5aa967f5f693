import contextlib
import itertools
import os
import socket
import struct
import time
import zlib

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from coachd.drivers.base import FaultKind, JointState, Lifecycle
from coachd.drivers.kuka_fri import (
    Command,
    FriDecodeError,
    FriDriver,
    FriVersion,
    Monitoring,
    Quality,
    SessionState,
    decode_command,
    decode_monitoring,
    encode_command,
    encode_monitoring,
    wire,
)
from coachd.drivers.kuka_fri.command_template import CommandTemplate
from coachd.drivers.kuka_fri.fast_decode import MonitoringDecoder
from coachd.drivers.kuka_fri.messages import (
    ClientCommandMode,
    OperationMode,
    OverlayType,
    SafetyState,
    frame,
)
from coachd.drivers.kuka_fri.session import FriSession
from tests.fri_helpers import emulator_report, free_udp_port, start_emulator

V1 = FriVersion.V1
# the emulator is a fresh interpreter: on a loaded 2-core machine its start takes seconds
EMULATED_ROBOT = {"bind": "127.0.0.1", "version": "1.x", "connect_timeout": 60.0}
IIWA_SPEED = np.array([1.48353, 1.48353, 1.745329, 1.308997, 2.268928, 2.356194, 2.356194])

# Real processes over real UDP on a shared 2-core VM: a scheduling hiccup of tens of
# ms can upset one run. Each test is re-run up to twice before it fails.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)

# A command for 2 joints [1.0, -2.0], sequence 1, reflected 2, FRI 1.x — built by hand
# from the field table: header (1: id 0x34001, 2: seq, 3: reflected), commandData
# (1: jointPosition → JointValues 1: unpacked doubles). No endOfMessageData: KUKA's
# client never sends it.
HEADER = bytes([0x0A, 0x08, 0x08, 0x81, 0x80, 0x0D, 0x10, 0x01, 0x18, 0x02])
JOINTS = b"\x09" + struct.pack("<d", 1.0) + b"\x09" + struct.pack("<d", -2.0)
COMMAND_DATA = bytes([0x12, 0x14, 0x0A, 0x12]) + JOINTS
GOLDEN_COMMAND = HEADER + COMMAND_DATA


def test_command_encodes_to_the_golden_bytes_and_back():
    cmd = Command(1, 2, np.array([1.0, -2.0]))
    assert encode_command(cmd, FriVersion.V1) == GOLDEN_COMMAND
    back = decode_command(GOLDEN_COMMAND, FriVersion.V1)
    assert (back.sequence, back.reflected) == (1, 2)
    np.testing.assert_array_equal(back.joint_position, [1.0, -2.0])


@settings(max_examples=300, deadline=None)
@given(
    version=st.sampled_from(list(FriVersion)),
    n=st.sampled_from([1, 6, 7, 14]),
    commands=st.lists(
        st.tuples(
            st.integers(0, 2**32 - 1),
            st.integers(0, 2**32 - 1),
            st.one_of(st.none(), st.lists(st.floats(allow_nan=False), min_size=14, max_size=14)),
        ),
        min_size=1,
        max_size=6,
    ),
)
def test_the_template_encoder_writes_the_reference_encoders_bytes(version, n, commands):
    """The driver's in-place encoders, Python and compiled, each reused across commands (with
    and without joints, counters of every length): byte for byte what encode_command builds."""
    from coachd_native import _fri

    template = CommandTemplate(n, version)
    tx, joints = np.zeros(256 + 9 * n, dtype=np.uint8), np.zeros(n)
    writer = _fri.CommandWriter(tx, joints, n, version.framed)
    for sequence, reflected, values in commands:
        q = None if values is None else np.array(values[:n])
        want = encode_command(Command(sequence, reflected, q), version)
        assert bytes(template.encode(sequence, reflected, q)) == want
        if q is not None:
            joints[:] = q
        assert bytes(tx[: writer.encode(sequence, reflected, q is not None)]) == want


def test_the_template_encoder_writes_the_golden_bytes():
    template = CommandTemplate(2, V1)
    assert bytes(template.encode(1, 2, np.array([1.0, -2.0]))) == GOLDEN_COMMAND
    assert bytes(template.encode(1, 2, None)) == HEADER


def test_packed_doubles_decode_like_unpacked():
    packed = b"\x0a\x10" + struct.pack("<2d", 1.0, -2.0)
    data = HEADER + bytes([0x12, 0x14, 0x0A, 0x12]) + packed
    np.testing.assert_array_equal(decode_command(data, FriVersion.V1).joint_position, [1.0, -2.0])


def test_fri_27_framing_length_and_crc():
    cmd = Command(1, 2, np.array([1.0, -2.0]))
    framed = encode_command(cmd, FriVersion.V2_7)
    body = framed[4:-4]
    assert struct.unpack("<I", framed[:4])[0] == len(body)
    assert struct.unpack("<I", framed[-4:])[0] == zlib.crc32(body)
    assert body == HEADER + COMMAND_DATA  # 2.7 has no endOfMessageData
    bad = framed[:-1] + bytes([framed[-1] ^ 0x01])
    with pytest.raises(FriDecodeError, match="CRC"):
        decode_command(bad, FriVersion.V2_7)
    with pytest.raises(FriDecodeError, match="frame says"):
        decode_command(framed[:-2], FriVersion.V2_7)


def monitoring(seq=5, state=SessionState.COMMANDING_ACTIVE, **kw):
    base = dict(
        sequence=seq,
        session_state=state,
        quality=Quality.EXCELLENT,
        send_period_ms=5,
        receive_multiplier=1,
        n_joints=7,
        measured_q=np.arange(7.0) / 10,
        ipo_q=np.full(7, 0.3),
    )
    base.update(kw)
    return Monitoring(**base)


@pytest.mark.parametrize("version", list(FriVersion))
def test_monitoring_round_trip(version):
    msg = monitoring(timestamp=(3, 1234))
    back = decode_monitoring(encode_monitoring(msg, version), version)
    assert back.session_state is SessionState.COMMANDING_ACTIVE
    np.testing.assert_array_equal(back.measured_q, msg.measured_q)
    np.testing.assert_array_equal(back.ipo_q, msg.ipo_q)
    assert back.timestamp == (3, 1234) and back.receive_multiplier == 1


def test_wrong_id_missing_required_fields_and_nan_are_rejected():
    from coachd.drivers.kuka_fri.messages import FriWrongMessageId

    with pytest.raises(FriWrongMessageId, match="message id 0x34001, expected 0x245142"):
        decode_monitoring(GOLDEN_COMMAND, FriVersion.V1)
    with pytest.raises(FriDecodeError, match="required"):
        decode_command(COMMAND_DATA, FriVersion.V1)  # no header
    nan = Command(1, 2, np.array([np.nan, 0.0]))
    with pytest.raises(FriDecodeError, match="NaN"):
        decode_command(encode_command(nan, FriVersion.V1), FriVersion.V1)
    with pytest.raises(FriDecodeError, match="exceeds"):
        decode_command(b"\x00" * 2000, FriVersion.V1)


def test_fuzzed_datagrams_never_crash_the_decoder():
    rng = np.random.default_rng(0)
    good = [encode_monitoring(monitoring(), v) for v in FriVersion]
    accepted = rejected = 0
    for i in range(6000):
        version = list(FriVersion)[i % 3]
        if i % 2:
            data = bytearray(good[i % 3])
            for _ in range(int(rng.integers(1, 6))):
                op = rng.integers(3)
                pos = int(rng.integers(max(len(data), 1)))
                if op == 0 and data:
                    data[pos] = int(rng.integers(256))
                elif op == 1:
                    del data[pos:]
                else:
                    data[pos:pos] = bytes(rng.integers(0, 256, int(rng.integers(1, 9))).tolist())
            data = bytes(data)
        else:
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 300))).tolist())
        try:
            decode_monitoring(data, version)
            accepted += 1
        except FriDecodeError:
            rejected += 1
    assert rejected > 3000 and accepted + rejected == 6000


@settings(max_examples=400, deadline=None)
@given(data=st.binary(max_size=400), version=st.sampled_from(list(FriVersion)))
def test_decoder_property_random_bytes_only_ever_reject(data, version):
    try:
        decode_monitoring(data, version)
        decode_command(data, version)
    except FriDecodeError:
        pass
    with contextlib.suppress(FriDecodeError):
        MonitoringDecoder(7, version).decode(data)


@settings(max_examples=400, deadline=None)
@given(
    version=st.sampled_from(list(FriVersion)),
    edits=st.lists(
        st.tuples(st.integers(0, 10_000), st.integers(0, 255), st.booleans()),
        min_size=1,
        max_size=6,
    ),
)
def test_decoder_property_mutated_messages_only_ever_reject(version, edits):
    data = bytearray(encode_monitoring(monitoring(), version))
    for pos, value, insert in edits:
        pos %= len(data) + 1
        if insert:
            data[pos:pos] = bytes([value])
        elif data:
            data[pos % len(data)] = value
    try:
        fast = MonitoringDecoder(7, version).decode(bytes(data))
    except FriDecodeError:
        fast = None
    assert fast is None or fast.measured_q is None or np.all(np.isfinite(fast.measured_q))
    try:
        msg = decode_monitoring(bytes(data), version)
    except FriDecodeError:
        return
    assert msg.measured_q is None or np.all(np.isfinite(msg.measured_q))
    if fast is not None and msg.measured_q is not None and msg.measured_q.size == 7:
        np.testing.assert_array_equal(fast.measured_q, msg.measured_q)
        assert (fast.sequence, fast.session_state) == (msg.sequence, msg.session_state)


CYCLE_FIELDS = (
    "sequence",
    "reflected",
    "session_state",
    "quality",
    "send_period_ms",
    "receive_multiplier",
    "safety_state",
    "operation_mode",
    "client_command_mode",
    "overlay_type",
    "timestamp",
)


def robot_message(seq: int, stamp: tuple[int, int], version: FriVersion, **kw) -> bytes:
    """A monitoring message as KUKA's controller sends it: all four joint vectors."""
    return encode_monitoring(
        monitoring(
            seq,
            reflected=seq // 2,
            timestamp=stamp,
            safety_state=SafetyState.NORMAL_OPERATION,
            operation_mode=OperationMode.AUTOMATIC,
            client_command_mode=ClientCommandMode.POSITION,
            overlay_type=OverlayType.JOINT,
            measured_torque=np.ones(7),
            external_torque=np.zeros(7),
            commanded_q=np.full(7, 0.2),
            **kw,
        ),
        version,
    )


@settings(max_examples=200, deadline=None)
@given(
    version=st.sampled_from(list(FriVersion)),
    seq=st.integers(0, 2**32 - 1),
    stamp=st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 999_999_999)),
    q=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=7, max_size=7),
    edits=st.lists(
        st.tuples(st.integers(0, 10_000), st.integers(0, 255), st.booleans()),
        max_size=4,
    ),
)
def test_a_kept_layout_decodes_exactly_what_the_full_walk_decodes(version, seq, stamp, q, edits):
    """A decoder that has learned the robot's layout (from other counters, stamps and
    joints) gives the same fields, or the same rejection, as a fresh one walking it all;
    the compiled reader (the driver's default codec) gives exactly what the Python one gives,
    values and rejection messages, by the same path."""
    learned = MonitoringDecoder(7, version)
    compiled = MonitoringDecoder(7, version, compiled=True)
    history = [robot_message(k + 1000, (k, 500_000_000 + k), version) for k in range(2)]
    # other layouts (counter lengths), then this one's from other values of the same lengths
    history.append(robot_message(seq ^ 1, (stamp[0] ^ 1, stamp[1] ^ 1), version))
    for message in history:
        learned.decode(message)
        compiled.decode(message)
    data = bytearray(robot_message(seq, stamp, version, measured_q=np.array(q)))
    for pos, value, insert in edits:
        pos %= len(data) + 1
        if insert:
            data[pos:pos] = bytes([value])
        elif data:
            data[pos % len(data)] = value
    fast_before = learned.fast
    try:
        got = learned.decode(memoryview(bytes(data)))
    except FriDecodeError as exc:
        got = exc
    try:
        want = MonitoringDecoder(7, version).decode(bytes(data))
    except FriDecodeError as exc:
        want = exc
    compiled_fast = compiled.fast
    try:
        native = compiled.decode(bytes(data))
    except FriDecodeError as exc:
        native = exc
    assert compiled.fast - compiled_fast == learned.fast - fast_before  # the same path
    if isinstance(got, FriDecodeError):
        assert isinstance(native, FriDecodeError) and str(native) == str(got)
    else:
        for name in CYCLE_FIELDS:
            assert getattr(native, name) == getattr(got, name), name
        np.testing.assert_array_equal(native.measured_q, got.measured_q)
        np.testing.assert_array_equal(native.ipo_q, got.ipo_q)
    assert isinstance(got, FriDecodeError) == isinstance(want, FriDecodeError), (got, want)
    if isinstance(want, FriDecodeError):
        return
    for name in CYCLE_FIELDS:
        assert getattr(got, name) == getattr(want, name), name
    np.testing.assert_array_equal(got.measured_q, want.measured_q)
    np.testing.assert_array_equal(got.ipo_q, want.ipo_q)
    if not edits:  # the robot's own message, new values only: the kept layout served it
        assert learned.fast == fast_before + 1


def test_kept_layouts_follow_the_session_and_stay_bounded():
    from coachd.drivers.kuka_fri.fast_decode import MAX_LAYOUTS

    dec = MonitoringDecoder(7, V1)
    states = list(SessionState)
    for k in range(200):
        state = states[(k // 10) % len(states)]  # a new state (a new layout) every 10
        msg = dec.decode(robot_message(k, (k, 400_000_000), V1, session_state=state))
        assert msg.session_state is state and msg.sequence == k
    assert dec.fast > 150 and len(dec._kept) <= MAX_LAYOUTS
    assert sum(len(v) for v in dec._layouts.values()) == len(dec._kept)


@pytest.mark.parametrize("version", list(FriVersion))
@pytest.mark.parametrize("packed", [False, True])
def test_the_cycle_decoder_reads_what_the_full_decoder_reads(version, packed):
    msg = monitoring(
        timestamp=(3, 1234),
        safety_state=SafetyState.NORMAL_OPERATION,
        operation_mode=OperationMode.AUTOMATIC,
        client_command_mode=ClientCommandMode.POSITION,
        overlay_type=OverlayType.JOINT,
        measured_torque=np.ones(7),
        commanded_q=np.full(7, 0.2),
    )
    if packed:  # the measured joints as one packed field (no monitorData otherwise)
        q = msg.measured_q
        msg.measured_q = msg.measured_torque = msg.commanded_q = msg.timestamp = None
        data = encode_monitoring(msg, version)
        body = data[4:-4] if version.framed else data
        body += wire.field_bytes(3, wire.field_bytes(1, wire.repeated_double_packed(1, q)))
        data = frame(body, version)
    else:
        data = encode_monitoring(msg, version)
    full = decode_monitoring(data, version)
    fast = MonitoringDecoder(7, version).decode(data)
    for name in (
        "sequence",
        "reflected",
        "session_state",
        "quality",
        "send_period_ms",
        "receive_multiplier",
        "safety_state",
        "operation_mode",
        "client_command_mode",
        "overlay_type",
        "timestamp",
    ):
        assert getattr(fast, name) == getattr(full, name), name
    np.testing.assert_array_equal(fast.measured_q, full.measured_q)
    np.testing.assert_array_equal(fast.ipo_q, full.ipo_q)
    with pytest.raises(FriDecodeError, match="6 values for a robot of 7"):
        MonitoringDecoder(7, version).decode(
            encode_monitoring(monitoring(measured_q=np.zeros(6)), version)
        )


def test_session_replies_by_state_counters_and_multiplier():
    s = FriSession(7)
    reply, _ = s.on_monitoring(monitoring(0, SessionState.IDLE))
    assert reply is None  # IDLE sends nothing
    reply, _ = s.on_monitoring(monitoring(1, SessionState.MONITORING_READY))
    assert reply is not None and reply.joint_position is None
    assert (reply.sequence, reply.reflected) == (0, 1)
    reply, _ = s.on_monitoring(monitoring(2, SessionState.COMMANDING_WAIT))
    np.testing.assert_array_equal(reply.joint_position, np.full(7, 0.3))  # IPO echoed
    s.start_commanding()
    s.command(np.full(7, 0.7))
    reply, _ = s.on_monitoring(monitoring(5, SessionState.COMMANDING_ACTIVE))
    np.testing.assert_array_equal(reply.joint_position, np.full(7, 0.7))
    assert (reply.sequence, reply.reflected) == (2, 5) and s.lost_packets == 2
    assert s.on_monitoring(monitoring(5))[0] is None and s.duplicates == 1
    assert s.on_monitoring(monitoring(4))[0] is None and s.stale == 1
    s2 = FriSession(7)
    replies = [s2.on_monitoring(monitoring(k, receive_multiplier=2))[0] for k in range(6)]
    # KUKA's phase: the Nth, 2Nth, … message is answered
    assert [r is not None for r in replies] == [False, True, False, True, False, True]


def test_session_faults_while_commanding():
    s = FriSession(7)
    s.on_monitoring(monitoring(0))
    s.commanding = True
    _, faults = s.on_monitoring(monitoring(1, quality=Quality.FAIR))
    assert [f.kind for f in faults] == [FaultKind.PROTOCOL]
    _, faults = s.on_monitoring(monitoring(2, SessionState.MONITORING_READY))
    assert any("left COMMANDING_ACTIVE" in f.message for f in faults)


def test_no_single_datagram_makes_the_genuine_stream_look_stale():
    s = FriSession(7, window=6)
    answered = []
    for seq in [10, 11, 12, (13 + 2**20), 13, 14, (15 + 2**20), (16 + 2**20), 15, 16, 17]:
        reply, _ = s.on_monitoring(monitoring(seq))
        answered.append(None if reply is None else reply.reflected)
    # far ahead: set aside; two in a row take over; the genuine stream takes back after two
    assert answered == [10, 11, 12, None, 13, 14, None, 16 + 2**20, None, 16, 17]
    assert s.out_of_window == 2 and s.stale == 1 and s.resyncs == 2
    # a forged counter a little ahead (within the window) costs at most one reply
    s = FriSession(7, window=6)
    got = [s.on_monitoring(monitoring(seq))[0] for seq in [1, 2, 6, 3, 4, 5, 6, 7]]
    assert [r is not None for r in got] == [True, True, True, False, True, True, True, True]


def test_missing_ipo_position_is_a_protocol_fault_never_a_zero_command():
    s = FriSession(7)
    s.on_monitoring(monitoring(0, SessionState.MONITORING_READY))
    reply, faults = s.on_monitoring(monitoring(1, SessionState.COMMANDING_WAIT, ipo_q=None))
    assert [f.kind for f in faults] == [FaultKind.PROTOCOL], faults
    assert "no IPO jointPosition" in faults[0].message
    assert reply is None  # KUKA's SDK throws; commanding zeros would drive the arm to zero


@pytest.mark.parametrize(
    ("mode", "overlay", "named"),
    [
        (ClientCommandMode.TORQUE, OverlayType.JOINT, "TORQUE"),
        (ClientCommandMode.WRENCH, OverlayType.CARTESIAN, "WRENCH"),
        (ClientCommandMode.POSITION, OverlayType.CARTESIAN, "CARTESIAN overlay"),
    ],
)
def test_a_position_client_refuses_a_torque_or_wrench_session(mode, overlay, named):
    s = FriSession(7)
    s.on_monitoring(monitoring(0, SessionState.MONITORING_READY))
    _, faults = s.on_monitoring(
        monitoring(1, SessionState.COMMANDING_WAIT, client_command_mode=mode, overlay_type=overlay)
    )
    assert [f.kind for f in faults] == [FaultKind.PROTOCOL] and named in faults[0].message
    assert s.refusal() is not None and named in s.refusal()


def test_stop_commanding_brakes_from_the_last_command_within_the_limits():
    s = FriSession(7, period=0.005)
    s.limit_motion(IIWA_SPEED, np.full(7, 10.0), np.full(7, 200.0))
    s.on_monitoring(monitoring(0, measured_q=np.zeros(7)))
    s.start_commanding()
    v = 0.8 * IIWA_SPEED  # moving at 80 % of the speed limit when the fault comes
    sent = []
    for k in range(1, 6):
        s.command(v * 0.005 * k)
        sent.append(s.on_monitoring(monitoring(k))[0].joint_position.copy())
    s.stop_commanding()
    for k in range(6, 200):
        reply, _ = s.on_monitoring(monitoring(k, ipo_q=np.full(7, 0.3)))
        sent.append(reply.joint_position.copy())
    steps = np.abs(np.diff(sent, axis=0))
    assert np.all(steps <= IIWA_SPEED * 0.005 * (1 + 1e-9))
    assert not s.braking and np.all(steps[-20:] == 0.0)  # at standstill: held, not the IPO
    assert np.all(np.abs(np.diff(steps, axis=0)) <= 10.0 * 0.005**2 * 1.01 + 1e-12)


def drive_session(port: int, period: float, *, version=FriVersion.V1, command=True):
    import gc

    from coachd.daemon.realtime import enable_realtime, restore_normal_scheduling

    # as the daemon does: no garbage collection pauses, SCHED_FIFO where permitted
    gc.collect()
    gc.freeze()
    gc.disable()
    enable_realtime(50, lock_memory=False)
    try:
        return _drive_session(port, period, version=version, command=command)
    finally:
        restore_normal_scheduling()
        gc.enable()
        gc.unfreeze()


def _drive_session(port: int, period: float, *, version=FriVersion.V1, command=True):
    drv = FriDriver(7, period, bind="127.0.0.1", port=port, version=version, connect_timeout=60)
    drv.limit_motion(IIWA_SPEED, 10.0, 200.0)
    drv.configure()
    state = JointState.zeros(7)
    q0 = None
    while True:
        drv.read(state)
        if (
            drv.session.state == SessionState.COMMANDING_ACTIVE
            and q0 is None
            and command
            and not drv.health.faulted
        ):
            drv.activate()
            q0, t0 = state.q.copy(), state.t
        if drv.lifecycle is Lifecycle.ACTIVE:
            drv.write(q0 + 0.05 * np.sin(2 * np.pi * (state.t - t0)))
        else:
            drv.advance()
        if any(f.kind is FaultKind.TIMEOUT for f in drv.health.faults):
            break
    drv.shutdown()
    return drv


@pytest.mark.slow
@pytest.mark.parametrize(
    ("period_ms", "version", "multiplier"),
    [(5, "1.x", 1), (2, "2.7", 1), (5, "2.5", 2), (5, "1.x", 3)],
)
def test_full_session_against_the_emulator_loses_no_reply(period_ms, version, multiplier, popen):
    # The robot emulator stands for a real-time controller whose clock never stops. On
    # this VM its own CPU is sometimes paused by the hypervisor for several periods
    # (bench/fri_latency.py --kernel-trace shows it); it then skips the ticks it missed,
    # which the driver rightly counts as lost messages, and that session says nothing
    # about the driver. Such a session is run again, at most ten times; any session in
    # which the robot kept its clock is judged in full.
    stalls = []
    for _ in range(10):
        port = free_udp_port()
        emu = start_emulator(
            popen,
            port,
            period_ms=period_ms,
            active=1.5,
            version=version,
            extra=("--receive-multiplier", str(multiplier)),
        )
        drv = drive_session(port, period_ms / 1000, version=FriVersion(version))
        rep = emulator_report(emu)
        if rep["skipped_ticks"] == 0:
            break
        stalls.append((rep["skipped_ticks"], rep["max_send_gap_ms"]))
    else:
        pytest.fail(f"the robot emulator's own clock stalled in every session: {stalls}")
    states = [s for _, s in rep["states"]]
    assert states == [
        "MONITORING_WAIT",
        "MONITORING_READY",
        "COMMANDING_WAIT",
        "COMMANDING_ACTIVE",
        "MONITORING_READY",
        "IDLE",
    ]
    # Every message the robot expected an answer to was answered. A reply may still reach
    # the robot too late when this VM's hypervisor stops the driver's CPU for more than two
    # send periods (bench/fri_latency.py --kernel-trace tells those pauses; at 2 ms one
    # comes every few minutes on a quiet machine, more often under load): each such reply
    # must be one the driver itself logged as sent late, never one it dropped or skipped.
    missed = {seq for seq, _ in rep["missed_seqs"]}
    assert len(missed) == rep["missed_replies"] < 100  # all of them listed
    logged_late = set(drv.late_log[: drv.late_replies, 0].tolist())
    assert missed <= logged_late, (sorted(missed - logged_late), rep["latency_us"])
    assert rep["bad_replies"] == 0
    assert rep["replies"] + rep["missed_replies"] == rep["expected_replies"] > 0
    assert rep["replies"] <= rep["sent"] / multiplier + 1  # only every multiplier-th answered
    assert drv.health.lost_packets == 0
    kinds = [f.kind for f in drv.health.faults]
    # commanding was ended by the robot (script end) and then the robot went silent
    assert FaultKind.PROTOCOL in kinds and kinds[-1] is FaultKind.TIMEOUT


def run_daemon_over_fri(popen, faults=(), active=1.6, period_ms=5):
    from dataclasses import replace

    from coachd.daemon.core import Phase
    from coachd.daemon.main import HAND_STARTED_PRIORITY
    from coachd.daemon.setup import daemon_setup, with_loop
    from tests.daemon_helpers import core_with_records

    port = free_udp_port()
    # a loaded 2-core machine wakes an unprivileged loop late, several periods in a row
    # (the robot-clocked lateness counts from the datagram's arrival): these tests are
    # about the protocol and the faults, not the loop's timing (bench/fri_latency.py)
    # The loop runs at the daemon's own priority (SCHED_FIFO, where permitted: CI runs as
    # root; core.close restores it). At normal priority on a busy machine it answered two
    # messages in one robot tick, and the emulated arm, a lag behind the newest command,
    # caught up the step it had missed at up to 1.6x the joint speed over that tick, which
    # the gate rightly refuses (velocity fault).
    setup = with_loop(
        daemon_setup("iiwa-fri", rate=1000 / period_ms),
        max_consecutive_misses=100,
        realtime_priority=HAND_STARTED_PRIORITY,
    )
    setup = replace(setup, driver_params=EMULATED_ROBOT | {"port": port})
    core, records = core_with_records(setup)
    # the robot opens FRI in MONITORING_WAIT and expects a reply to its first message:
    # the client binds (core.start) long before the emulator's interpreter has started
    emu = start_emulator(popen, port, period_ms=period_ms, active=active, faults=faults)
    core.start()
    try:
        core.run(
            2000,
            until=lambda: (
                core.driver.session.state == SessionState.COMMANDING_ACTIVE
                or core.phase is Phase.FAULT
            ),
        )
        core.arm()
        core.run(2)
        core.start_rollout()
        core.run(
            2000,
            until=lambda: (
                (core.rollouts > 0 and core.phase is Phase.ARMED) or core.phase is Phase.FAULT
            ),
        )
        phase = core.phase
        if phase is Phase.ARMED:
            core.disarm()
            core.run(2)
        # keep answering (disarmed, or braking and holding after a fault) until the robot's
        # script ends and the emulator exits
        core.run(5000, until=lambda: emu.poll() is not None)
    finally:
        core.close()
    return phase, core, records, emulator_report(emu)


@pytest.mark.slow
def test_daemon_executes_a_primitive_over_fri_like_over_the_sim_driver(popen):
    from coachd.daemon.core import Phase
    from coachd.daemon.setup import daemon_setup, with_loop
    from tests.daemon_helpers import core_with_records

    phase, core, records, rep = run_daemon_over_fri(popen)
    assert phase is Phase.ARMED, core.gate.latched
    (rec,) = records
    assert rec["completed"]
    # the emulated robot's measured joints follow the commanded trajectory (5 ms lag)
    assert np.abs(rec["q"] - rec["q_command"]).max() < 0.01
    assert rep["missed_replies"] == 0  # from the first message on (it opened in MONITORING_WAIT)
    assert rep["wrong_reflection"] == 0
    # the disarm at rest and the robot's end of the overlay: no commanded jump either
    assert rep["step_faults"] == 0 and rep["max_step_of_limit"] <= 1.0
    # the same primitive on the MuJoCo driver commands the same trajectory
    sim = with_loop(daemon_setup("sim-iiwa", rate=200.0), pace=False)
    sim_core, sim_records = core_with_records(sim)
    sim_core.start()
    sim_core.arm()
    sim_core.run(2)
    sim_core.start_rollout()
    sim_core.run(3000, until=lambda: sim_core.rollouts > 0 and sim_core.phase is Phase.ARMED)
    sim_core.close()
    (srec,) = sim_records
    assert srec["q_command"].shape == rec["q_command"].shape
    np.testing.assert_allclose(srec["q_command"], rec["q_command"], atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "kind"),
    [
        # silent for three read timeouts (20 periods: 0.1 s): a drop of exactly one left it
        # to a wake-up of the loaded machine whether the timeout or the robot's end of the
        # overlay (its quality falls after two lost replies) was seen first
        ("drop@1.0+0.3", FaultKind.TIMEOUT),
        ("corrupt@1.0", FaultKind.DECODE_ERROR),
        ("poor@1.0+0.1", FaultKind.PROTOCOL),
        ("safety_stop@1.0+0.1", FaultKind.ROBOT_SAFETY),
        ("t1@1.0", FaultKind.MODE_CHANGE),
        ("end@1.0", FaultKind.PROTOCOL),
    ],
)
def test_each_fault_hook_gives_its_typed_fault_and_a_safe_stop(fault, kind, popen):
    from coachd.daemon.core import Phase
    from coachd.safety import SafetyRule

    phase, core, records, rep = run_daemon_over_fri(popen, faults=(fault,))
    assert phase is Phase.FAULT
    # the fault stopped the loop, never the command: the driver continued it to standstill
    # (the robot's own monitoring counts any step beyond the speed limit as a fault)
    assert rep["step_faults"] == 0 and rep["max_step_of_limit"] <= 1.0, rep["max_step_of_limit"]
    assert not core.driver.braking
    assert core.gate.latched.rule is SafetyRule.DRIVER
    assert core.driver.health.faults[0].kind is kind, core.driver.health.faults
    assert core.driver.lifecycle is not Lifecycle.ACTIVE  # stopped commanding at once
    assert records and not records[-1]["completed"]
    # nothing was commanded after the fault
    rec = records[-1]
    assert rec["t"][-1] <= core.driver.health.faults[0].t + 0.011


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "counter"),
    [
        ("drop@1.0", "lost_packets"),
        ("duplicate@1.0+0.05", "duplicates"),
        ("reorder@1.0", "stale"),
        ("delay@1.0", "stale"),
    ],
)
def test_transient_packet_faults_are_counted_not_fatal(fault, counter, popen):
    from coachd.daemon.core import Phase

    phase, core, records, rep = run_daemon_over_fri(popen, faults=(fault,))
    assert phase is Phase.ARMED, core.gate.latched
    assert records[-1]["completed"]
    assert getattr(core.driver.session, counter) >= 1
    # the robot names each reply it counted lost while commanding, by sequence and time
    assert len(rep["lost_replies"]) == rep["missed_while_commanding"]
    if counter == "lost_packets":  # a dropped message is one
        assert rep["lost_replies"]


@pytest.mark.slow
def test_daemon_ends_promptly_when_the_robot_goes_silent_while_commanding(popen):
    """The robot stops sending mid-roll-out: one read timeout raises the fault, and the stop
    ends at once (no 5 s of cycles each waiting out another timeout), saying why."""
    from coachd.config.loader import load_profile
    from coachd.daemon.main import run_daemon

    port = free_udp_port()
    emu = start_emulator(popen, port, active=3.0, faults=("drop@1.2+60",))
    loaded = load_profile(
        "iiwa-fri",
        [
            "driver.bind=127.0.0.1",
            f"driver.port={port}",
            "driver.connect_timeout=60",
            "loop.max_consecutive_misses=100",  # about the exit, not the loop's timing
        ],
    )
    try:
        result = run_daemon(loaded, mode="repeat", bus=None)
    finally:
        emu.kill()
        emu.communicate()
    assert result["fault"] is not None and result["fault"].startswith("timeout"), result["fault"]
    stop = result["stop"]
    assert stop["seconds"] == 0.0  # no further cycle: each would wait out the read timeout
    assert "in FAULT" in stop["ended_by"] and "timeout" in stop["ended_by"], stop
    assert stop["wall_seconds"] < 1.0


@pytest.mark.slow
def test_the_emulator_faults_a_commanded_step_beyond_the_speed_limit(popen):
    port = free_udp_port()
    emu = start_emulator(popen, port, active=1.0)
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port, connect_timeout=60)
    drv.limit_motion(IIWA_SPEED, 10.0, 200.0)
    drv.configure()
    state = JointState.zeros(7)
    try:
        while not any(f.kind is FaultKind.TIMEOUT for f in drv.health.faults):
            drv.read(state)
            if drv.session.state == SessionState.COMMANDING_ACTIVE and not drv.health.faulted:
                if drv.lifecycle is not Lifecycle.ACTIVE:
                    drv.activate()
                    q0 = state.q.copy()
                drv.write(q0 + 0.05)  # 0.05 rad in one 5 ms cycle: 10 rad/s
            else:
                drv.advance()
    finally:
        drv.shutdown()
    rep = emulator_report(emu)
    assert rep["step_faults"] >= 1 and rep["max_step_of_limit"] > 1.0
    states = [s for _, s in rep["states"]]
    assert states[states.index("COMMANDING_ACTIVE") + 1] == "MONITORING_READY"  # overlay ended
    assert FaultKind.PROTOCOL in [f.kind for f in drv.health.faults]  # we saw it end


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["forge@1.0+0.05", "foreign@1.0+0.05"])
def test_forged_and_foreign_datagrams_cannot_silence_or_steer_the_driver(fault, popen):
    """Each carries a sequence counter 2^20 ahead and joints 0.1 rad off; one comes from the
    robot's own address, the other from a stranger's. The session stays alive throughout."""
    from coachd.daemon.core import Phase

    phase, core, records, rep = run_daemon_over_fri(popen, faults=(fault,))
    assert phase is Phase.ARMED, core.gate.latched
    assert records[-1]["completed"]
    drv = core.driver
    if fault.startswith("forge"):
        assert rep["forged_sent"] >= 5 and drv.session.out_of_window >= 5
    else:
        assert rep["foreign_sent"] >= 5 and drv.foreign >= 5
        assert rep["foreign_replies"] == 0  # the stranger got no answer
    assert rep["forged_replies"] == 0  # nothing answered a datagram that was not the robot's
    rec = records[-1]
    # never read the joints shifted by 0.1 rad (what is left is the robot's tracking lag)
    assert np.abs(rec["q"] - rec["q_command"]).max() < 0.05


def test_read_never_blocks_past_its_timeout_under_a_stream_of_bad_datagrams():
    """Undecodable datagrams from the robot's address and valid-looking ones from another
    address keep arriving every millisecond: read() still ends with a TIMEOUT in time."""
    import threading

    port = free_udp_port()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    robot_address = f"127.0.0.1:{robot.getsockname()[1]}"
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port, timeout_periods=10, robot=robot_address)
    stop = threading.Event()

    def robot_side():
        time.sleep(0.3)  # configure() is listening by then
        robot.sendto(encode_monitoring(monitoring(0, SessionState.MONITORING_READY), V1), target)
        good = encode_monitoring(monitoring(1, SessionState.MONITORING_READY), V1)
        while not stop.is_set():
            robot.sendto(b"\x00" + good, target)  # field number 0: undecodable
            stranger.sendto(good, target)  # decodable, but not from the robot
            time.sleep(0.001)

    target = ("127.0.0.1", port)
    flood = threading.Thread(target=robot_side, daemon=True)
    try:
        flood.start()
        drv.configure()
        drv.read(JointState.zeros(7))  # the robot's first message
        t0 = time.monotonic()
        drv.read(JointState.zeros(7))
        elapsed = time.monotonic() - t0
    finally:
        stop.set()
        flood.join()
        drv.shutdown()
        robot.close()
        stranger.close()
    kinds = [f.kind for f in drv.health.faults]
    assert FaultKind.TIMEOUT in kinds and FaultKind.DECODE_ERROR in kinds
    assert drv.foreign > 0 and drv.rejected > 0
    assert "from other addresses" in drv.health.faults[-1].message
    assert elapsed < 1.0  # the read timeout is 50 ms; on main this read lasts as long as the flood


def configure_against(drv: FriDriver, robot: socket.socket, first: bytes) -> None:
    """configure() binds, the first read waits for the robot: send it ``first`` until it has
    it (the repeats are duplicates, which the driver ignores)."""
    import threading

    done = threading.Event()

    def keep_sending():
        while not done.wait(0.05):
            robot.sendto(first, ("127.0.0.1", drv.port))

    sender = threading.Thread(target=keep_sending, daemon=True)
    sender.start()
    try:
        drv.configure()
        drv.read(JointState.zeros(drv.n_joints))
    finally:
        done.set()
        sender.join()


def test_a_state_sample_never_mixes_two_datagrams():
    """A message without measured joints leaves the whole sample (q, qd, t) as it was."""
    port = free_udp_port()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", port)
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port)
    q1 = np.arange(7.0) / 10
    try:
        configure_against(
            drv, robot, encode_monitoring(monitoring(0, timestamp=(1, 0), measured_q=q1), V1)
        )
        state = JointState.zeros(7)
        robot.sendto(encode_monitoring(monitoring(1, timestamp=(1, 5_000_000)), V1), target)
        drv.read(state)
        before = (state.q.copy(), state.qd.copy(), state.t)
        robot.sendto(
            encode_monitoring(monitoring(2, timestamp=(1, 10_000_000), measured_q=None), V1),
            target,
        )
        drv.read(state)
    finally:
        drv.shutdown()
        robot.close()
    np.testing.assert_array_equal(state.q, before[0])
    np.testing.assert_array_equal(state.qd, before[1])
    assert state.t == before[2] == 1.005
    assert drv.health.faults[0].kind is FaultKind.PROTOCOL
    assert "measuredJointPosition" in drv.health.faults[0].message


@pytest.mark.slow
@pytest.mark.parametrize("multiplier", [1, 2, 3])
def test_every_message_is_answered_from_the_first_one_with_kukas_phase(multiplier, popen):
    """The robot opens FRI in MONITORING_WAIT before the daemon starts: the first message,
    read in DaemonCore.start(), and every one after it get their reply, on the Nth, 2Nth, …
    message for receive multiplier N."""
    from dataclasses import replace

    from coachd.daemon.core import Phase
    from coachd.daemon.setup import build_core, daemon_setup

    port = free_udp_port()
    setup = daemon_setup("iiwa-fri", rate=200)
    setup = replace(setup, driver_params=EMULATED_ROBOT | {"port": port})
    core = build_core(setup)
    emu = start_emulator(
        popen,
        port,
        active=0.2,
        # late but answered counts as answered here: this is about replies, not latency
        extra=("--receive-multiplier", str(multiplier), "--late-after", "100"),
    )
    try:
        core.start()
        core.run(3000, until=lambda: core.phase is Phase.FAULT)  # until the robot goes silent
    finally:
        core.close()
    rep = emulator_report(emu)
    assert rep["states"][0] == [0.0, "MONITORING_WAIT"]
    assert rep["missed_replies"] == 0 and rep["wrong_reflection"] == 0, rep["missed_seqs"]
    assert rep["replies"] == rep["expected_replies"] > 0
    assert core.driver.sent == core.driver.session.replies == rep["replies"]


def test_the_emulator_reflects_our_counter_and_reports_the_commanded_position(popen):
    """KUKA's own example client exits on IDLE: the default session opens in MONITORING_WAIT.
    The robot reflects the client's sequence counter and (1.x) its commanded position."""
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(60.0)  # the emulator's interpreter may take seconds to start
    emu = start_emulator(popen, client.getsockname()[1], active=0.1)
    seen = []
    try:
        for k in range(40):
            data, addr = client.recvfrom(2048)
            msg = decode_monitoring(data, V1)
            seen.append(msg)
            client.sendto(encode_command(Command(1000 + k, msg.sequence), V1), addr)
    finally:
        client.close()
        rep = emulator_report(emu)
    assert seen[0].session_state is SessionState.MONITORING_WAIT and seen[0].sequence == 0
    # each message reflects our latest reply (on a loaded machine one may still be on its way)
    reflected = [m.reflected for m in seen]
    # (the first message, and those sent before our reply to it arrived, reflect 0)
    assert reflected[0] == 0 and reflected == sorted(reflected)
    assert set(reflected) <= {0} | {1000 + k for k in range(40)} and reflected[-1] >= 1030
    assert all(m.commanded_q is not None and m.commanded_q.size == 7 for m in seen)
    assert rep["wrong_reflection"] == 0


def drain(sock: socket.socket) -> list[bytes]:
    sock.setblocking(False)
    out = []
    while True:
        try:
            out.append(sock.recvfrom(2048)[0])
        except BlockingIOError:
            return out


@settings(max_examples=2, deadline=None, phases=[Phase.generate])  # no shrinking: seconds each
@given(seed=st.integers(0, 2**32 - 1))
def test_driver_loop_property_answers_again_after_20000_mutated_datagrams(seed):
    """Mutated datagrams from the robot's own address, interleaved with genuine ones (four to
    one), through the real driver on a real socket: nothing escapes as an exception, no read
    blocks past its timeout, and afterwards every genuine message is answered again."""
    rng = np.random.default_rng(seed)
    port = free_udp_port()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(1.0)
    target = ("127.0.0.1", port)
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port, timeout_periods=4)
    state = JointState.zeros(7)
    seq = 0

    def genuine(k):
        return encode_monitoring(monitoring(k, SessionState.MONITORING_READY, timestamp=(k, 0)), V1)

    recent = []  # this cycle's genuine message and the three before

    def mutated():
        data = bytearray(recent[-1 - int(rng.integers(0, len(recent)))])
        for _ in range(int(rng.integers(1, 5))):
            pos = int(rng.integers(len(data)))
            op = rng.integers(3)
            if op == 0:
                data[pos] = int(rng.integers(256))
            elif op == 1:
                del data[pos : pos + int(rng.integers(1, 9))]
            else:
                data[pos:pos] = bytes(rng.integers(0, 256, int(rng.integers(1, 9))).tolist())
        return bytes(data)

    def exchange(k, bad):
        recent.append(genuine(k))
        del recent[:-4]
        for _ in range(bad):
            robot.sendto(mutated(), target)
        robot.sendto(recent[-1], target)
        drv.read(state)
        drv.advance()

    try:
        configure_against(drv, robot, genuine(seq))
        robot.recvfrom(2048)
        robot.setblocking(False)
        for _ in range(2_500):  # 10,000 mutated datagrams per example
            seq += 1
            exchange(seq, 4)
        drain(robot)
        taken = -1
        while taken != (taken := drv.session.received + drv.rejected + drv.session.duplicates):
            drv.read(state)  # take what is still queued from the fuzz phase (till a timeout)
            drv.advance()
        drain(robot)
        answered = set()
        for _ in range(40):
            seq += 1
            exchange(seq, 0)
            time.sleep(0.001)
            answered.update(decode_command(d, V1).reflected for d in drain(robot))
    finally:
        drv.shutdown()
        robot.close()
    # a decodable mutation can have put the stream a few counts ahead: two messages take it
    # back, and from then on every genuine message is answered
    assert set(range(seq - 37, seq + 1)) <= answered, sorted(answered)
    assert drv.rejected > 1000


@pytest.mark.parametrize("codec", ["compiled", "python"])
def test_the_per_datagram_path_keeps_no_memory(codec):
    """Receive, decode, session, encode and send, thousands of times over a real socket,
    with either codec: nothing the driver allocates per datagram outlives it (tracemalloc),
    and what it allocates while handling one stays small (no message objects, no datagram
    copies beyond the Python layout compare's integer)."""
    import tracemalloc

    port = free_udp_port()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    target = ("127.0.0.1", port)
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port, codec=codec)
    drv.limit_motion(IIWA_SPEED, 10.0, 200.0)
    state = JointState.zeros(7)
    q = np.zeros(7)

    # 5 ms robot cycles: the time stamp's varint changes length now and then
    messages = [robot_message(k, (k // 200, (k % 200) * 5_000_000), V1) for k in range(1800)]

    def exchange(k):
        robot.sendto(messages[k], target)
        drv.read(state)
        drv.write(q)
        robot.recv(2048)

    only_driver = [tracemalloc.Filter(True, "*kuka_fri*")]
    try:
        configure_against(drv, robot, robot_message(0, (0, 0), V1))
        robot.recv(2048)
        for k in range(1, 300):
            exchange(k)
        q[:] = state.q
        drv.activate()
        robot.settimeout(5.0)
        tracemalloc.start()
        try:
            for k in range(300, 800):
                exchange(k)
            before = tracemalloc.take_snapshot().filter_traces(only_driver)
            peak = 0
            for k in range(800, 1800):
                current = tracemalloc.get_traced_memory()[0]
                tracemalloc.reset_peak()
                exchange(k)
                peak = max(peak, tracemalloc.get_traced_memory()[1] - current)
            after = tracemalloc.take_snapshot().filter_traces(only_driver)
        finally:
            tracemalloc.stop()
    finally:
        drv.shutdown()
        robot.close()
    # the steady state: by a kept layout in Python, or whole in the compiled SessionStep
    taken = drv.steady if codec == "compiled" else drv._decoder.fast
    assert taken > 1700 and drv.sent >= 1799
    grown = sum(d.size_diff for d in after.compare_to(before, "lineno"))
    assert grown <= 0, after.compare_to(before, "lineno")[:5]
    assert peak < 4096, peak


@pytest.mark.slow
def test_a_stalled_robot_skips_its_missed_ticks_and_keeps_commanding(popen):
    """A robot controller keeps its own clock. The emulator, stopped for 60 ms while
    COMMANDING_ACTIVE (SIGSTOP: a loaded host that descheduled it), skips the ticks it
    missed — its counter and time stamp jump, as over lost packets — instead of sending
    them back to back with stamps a period apart (which a client reads as the joints
    standing still and then moving at ~2× their speed: the gate's VELOCITY fault). It
    grades our replies by when they arrived (the kernel's stamp), not by when it woke up
    to read them, so its own stall does not end the session. Switched off (SIGTERM), it
    ends its script at once and still reports."""
    import signal

    period = 0.005
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.setsockopt(socket.SOL_SOCKET, 35, 1)  # SO_TIMESTAMPNS: the kernel's arrival time
    client.settimeout(60.0)  # the emulator's interpreter may take seconds to start
    emu = start_emulator(popen, client.getsockname()[1], active=5.0)
    seen = []  # (arrival s, sequence, robot time stamp s)
    stalled_at = None
    k = 0
    try:
        while True:
            try:
                data, ancillary, _, addr = client.recvmsg(2048, socket.CMSG_SPACE(16))
            except TimeoutError:
                break
            client.settimeout(1.0)
            msg = decode_monitoring(data, V1)
            if msg.session_state is SessionState.IDLE and seen:
                break
            sec, nsec = struct.unpack("@ll", ancillary[0][2][:16])
            seen.append(
                (sec + nsec * 1e-9, msg.sequence, msg.timestamp[0] + msg.timestamp[1] * 1e-9)
            )
            q = msg.ipo_q if msg.ipo_q is not None else None  # hold the robot's own path
            client.sendto(encode_command(Command(k, msg.sequence, q), V1), addr)
            k += 1
            commanding = msg.session_state is SessionState.COMMANDING_ACTIVE
            if stalled_at is not None and len(seen) > stalled_at + 30:
                os.kill(emu.pid, signal.SIGTERM)  # enough seen: switch the robot off
                break
            if commanding and stalled_at is None and k > 40:
                stalled_at = len(seen)
                os.kill(emu.pid, signal.SIGSTOP)
                time.sleep(0.06)
                os.kill(emu.pid, signal.SIGCONT)
    finally:
        client.close()
        rep = emulator_report(emu)
    assert stalled_at is not None
    active = [s for _, s in rep["states"] if s == "COMMANDING_ACTIVE"]
    assert active == ["COMMANDING_ACTIVE"], rep["states"]  # held until switched off
    assert rep["step_faults"] == 0 and rep.get("ended_by") is None
    after = seen[stalled_at - 1 : stalled_at + 12]
    jumps = [b[1] - a[1] for a, b in itertools.pairwise(after)]
    assert max(jumps) >= 8, jumps  # the skipped ticks' counters are gone ...
    for a, b in itertools.pairwise(seen):  # ... and every time stamp is the robot's clock
        assert b[2] - a[2] == pytest.approx((b[1] - a[1]) * period, abs=1e-6)
    # never a burst: at most a pair arrives closer than a fifth of a period (a tick sent late
    # within its period, the next on time), where replaying the stall sends ~12 back to back
    bursts = sum(1 for a, b in itertools.pairwise(after) if b[0] - a[0] < period / 5)
    assert bursts <= 2, [round((b[0] - a[0]) * 1e3, 2) for a, b in itertools.pairwise(after)]
    assert rep["skipped_ticks"] >= 8


# one robot cycle of the agreement test: what comes before the genuine message (nothing, a
# duplicate, an older one, one far ahead), its counter step, the session's state and
# quality, the receive multiplier, and what the loop does (arm, disarm, re-arm after a fault)
AGREEMENT_STEP = st.tuples(
    st.sampled_from(["none"] * 6 + ["duplicate", "older", "far_ahead"]),
    st.sampled_from([1] * 8 + [2, 3]),
    st.sampled_from(
        [SessionState.COMMANDING_ACTIVE] * 12
        + [SessionState.MONITORING_READY, SessionState.COMMANDING_WAIT, SessionState.IDLE]
    ),
    st.sampled_from([Quality.EXCELLENT] * 10 + [Quality.GOOD, Quality.FAIR]),
    st.sampled_from([1] * 10 + [2, 3]),
    st.sampled_from(["none"] * 8 + ["arm", "disarm", "rearm"]),
)


def run_agreement(codec: str, steps: list, joints: np.ndarray) -> tuple[list, int]:
    """Drive one driver through ``steps`` over a real socket; everything it shows per cycle
    (the reply datagrams, counters, the joint state, faults, lifecycle and braking), and how
    many messages the compiled steady state took."""
    port = free_udp_port()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    target = ("127.0.0.1", port)
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port, codec=codec, timeout_periods=40)
    drv.limit_motion(IIWA_SPEED, 10.0, 200.0)
    state = JointState.zeros(7)
    seq, seen = 0, []

    def message(k, i, state_, quality, multiplier):
        commanding = state_ in (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)
        return robot_message(
            k,
            (k // 200, (k % 200) * 5_000_000),  # the stamp's varint changes length now and then
            V1,
            state=state_,
            quality=quality,
            receive_multiplier=multiplier,
            measured_q=joints[i % len(joints)],
            ipo_q=np.full(7, 0.3) + 1e-3 * i if commanding else None,
        )

    try:
        configure_against(drv, robot, message(0, 0, SessionState.MONITORING_WAIT, Quality.GOOD, 1))
        for i, (noise, gap, state_, quality, multiplier, action) in enumerate(steps):
            if action == "arm" and drv.lifecycle is Lifecycle.INACTIVE:
                with contextlib.suppress(Exception):  # refused: not ACTIVE, braking, faults
                    drv.activate()
            elif action == "disarm":
                drv.deactivate()
            elif action == "rearm":
                drv.clear_faults()
            previous = seq
            seq += gap
            if noise == "duplicate":
                robot.sendto(message(previous, i, state_, quality, multiplier), target)
            elif noise == "older":
                robot.sendto(message(previous - 5, i, state_, quality, multiplier), target)
            elif noise == "far_ahead":
                robot.sendto(message(previous + (1 << 20), i, state_, quality, multiplier), target)
            robot.sendto(message(seq, i, state_, quality, multiplier), target)
            drv.read(state)
            if drv.lifecycle is Lifecycle.ACTIVE:
                drv.write(state.q + 1e-4 * np.sin(i))  # a small move, within the limits
            else:
                drv.advance()
            s = drv.session
            seen.append(
                (
                    i,
                    s.last_sequence,
                    s.lost_packets,
                    s.received,
                    s.replies,
                    s.duplicates,
                    s.stale,
                    s.out_of_window,
                    drv.sent,
                    state.q.tolist(),
                    state.qd.tolist(),
                    state.t,
                    [(f.kind, f.message) for f in drv.health.faults],
                    drv.lifecycle,
                    drv.braking,
                )
            )
        time.sleep(0.05)
        seen.append(drain(robot))  # every reply, in order
    finally:
        drv.shutdown()
        robot.close()
    return seen, drv.steady


@settings(max_examples=12, deadline=None)
@given(
    steps=st.lists(AGREEMENT_STEP, min_size=20, max_size=80),
    joints=st.lists(
        st.lists(st.floats(-2.9, 2.9, allow_nan=False), min_size=7, max_size=7).map(np.array),
        min_size=1,
        max_size=4,
    ),
)
def test_the_compiled_steady_state_answers_exactly_as_the_python_session(steps, joints):
    """The compiled cycle (SessionStep: the steady state in C++) and the pure-Python session
    on the same datagrams: the same reply bytes, counters, joint states, faults, lifecycle
    and braking, every cycle — through state changes, lost and duplicate messages, forged
    counters, receive multipliers, arming, disarming (braking) and faults."""
    # first a steady stretch, monitoring and then commanding, so every example has one
    calm = ("none", 1, SessionState.COMMANDING_ACTIVE, Quality.EXCELLENT, 1, "none")
    arm = (*calm[:-1], "arm")
    steps = [calm] * 6 + [arm] + [calm] * 6 + steps
    compiled, steady = run_agreement("compiled", steps, joints)
    python, none = run_agreement("python", steps, joints)
    for c, p in zip(compiled, python, strict=True):
        assert c == p, (c, p)
    assert none == 0 and steady > 0  # the compiled run took the steady state in C++


@pytest.mark.parametrize("codec", ["compiled", "python"])
def test_a_late_reply_is_split_by_the_kernels_arrival_stamp(codec):
    """Each datagram carries the kernel's arrival stamp. A message that arrived while the
    driver was busy elsewhere is counted queued behind the daemon's work, not as a late
    wake-up; one that arrived while it waited is counted from its arrival. Replies a send
    period or more after arrival are kept with the robot's counter, and named at shutdown."""
    port = free_udp_port()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    target = ("127.0.0.1", port)
    drv = FriDriver(7, 0.005, bind="127.0.0.1", port=port, codec=codec, timeout_periods=100)
    state = JointState.zeros(7)
    messages = [robot_message(k, (1, k * 5_000_000), V1) for k in range(12)]
    try:
        configure_against(drv, robot, messages[0])
        for k in range(1, 10):  # the steady state (codec "compiled": the C++ step)
            robot.sendto(messages[k], target)
            drv.read(state)
            drv.advance()
        before = drv.late_replies
        robot.sendto(messages[10], target)
        time.sleep(0.03)  # the daemon busy elsewhere: the message waits in the socket
        drv.read(state)
        drv.advance()
        queued = (drv.arrival_ns, drv.called_ns, drv.ready_ns, drv.returned_ns, drv.tx_ns)
        late = drv.late_log[before].tolist()
        # now the driver waits first and the message comes to it
        import threading

        # (0.2 s: the read is under way long before, even on a loaded machine)
        later = threading.Timer(0.2, robot.sendto, (messages[11], target))
        later.start()
        drv.read(state)
        later.join()
        waited = (drv.arrival_ns, drv.called_ns, drv.ready_ns, drv.returned_ns)
        summary = drv.late_summary()
    finally:
        drv.shutdown()
        robot.close()
    arrival, called, ready, returned, tx = queued
    assert arrival + 25_000_000 <= called == ready <= returned  # 30 ms in the socket
    assert drv.late_replies > before
    assert late[0] == 10 and late[1] == arrival and late[5] == tx  # the robot's counter
    assert "message 10: " in summary and "queued behind the daemon's work" in summary
    arrival, called, ready, returned = waited
    assert called < arrival == ready <= returned  # the wait was the robot's, not late
    assert drv.woke_late_ns == returned - arrival
    if codec == "compiled":
        assert drv.steady >= 9
