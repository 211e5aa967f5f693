"""The FRI client's per-message logic, free of sockets (so it can be tested alone).

For each monitoring message, :meth:`FriSession.observe` checks the robot's
sequence (gaps = lost packets), follows the session state and raises typed
faults; :meth:`FriSession.reply` then says what to answer, as KUKA's client
does — nothing in IDLE, a bare header while monitoring, the IPO position in
COMMANDING_WAIT, and in COMMANDING_ACTIVE our target while commanding, else
the continuation of the last command to standstill (never the IPO position
once we have moved the robot away from it) — on the Nth, 2Nth, … message
for receive multiplier N, with our own sequence counter and the robot's
reflected.

Sequence judgement: a message 1…``window`` ahead of the last one is the next
cycle (the ones between were lost); the same counter again is a duplicate;
anything else (older, or far ahead) is set aside and becomes the stream
only if the next message continues it. So no single datagram can make the
genuine messages look stale — a forged counter far ahead costs nothing, one
a little ahead at most one reply — and a robot that restarts its counter is
followed after two messages.

**Registers.** The counters and flags the steady state changes (sequence, counts,
the multiplier's phase, our reply counter, the commanding flags, the robot's
time stamp) live in two numpy arrays, :attr:`FriSession.registers` (int64) and
:attr:`FriSession.clock` (float64), behind plain attributes. The driver's
compiled cycle (``coachd_native._fri.SessionStep``, codec ``compiled``) takes
the steady-state message — the same kept layout as the last one this class
judged steady, the next counter within the window, not braking — in C++ on the
same registers, with exactly this class's arithmetic; everything else (the
first message, a new layout, a gap beyond the window, a duplicate, braking) is
this class's, as it is for every message with codec ``python``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coachd.drivers.base import FaultKind
from coachd.drivers.kuka_fri.brake import Brake
from coachd.drivers.kuka_fri.messages import (
    ClientCommandMode,
    Command,
    Monitoring,
    OperationMode,
    OverlayType,
    Quality,
    SafetyState,
    SessionState,
)

FloatArray = NDArray[np.float64]
COMMANDING = (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)
# what this client commands: joint positions in a joint overlay (None: the robot did not say)
ACCEPTED_COMMAND_MODES = (None, ClientCommandMode.POSITION)
ACCEPTED_OVERLAYS = (None, OverlayType.JOINT)


# FriSession.registers: the steady state, shared with the compiled SessionStep (its enum)
(
    R_LAST_SEQ,  # the stream's counter, -1: none yet
    R_CANDIDATE,  # an out-of-stream counter that becomes the stream if continued, -1: none
    R_LOST,
    R_RECEIVED,
    R_REPLIES,
    R_SINCE_REPLY,
    R_REPLY_SEQ,
    R_MULTIPLIER,
    R_WINDOW,
    R_COMMANDING,
    R_HISTORY_N,
    R_STEADY_LAYOUT,  # the compiled cycle's: the kept layout judged steady (-1: none)
    R_REPLY_KIND,  # ... what a steady message is answered with (REPLY_*)
    R_DEFER,  # ... 1: the reply waits for write() (the driver is commanding)
    R_PENDING,  # ... a reply waiting: its sequence, reflected, with joints
    R_PENDING_SEQ,
    R_PENDING_REFLECTED,
    R_PENDING_JOINTS,
    R_SENT,  # ... replies sent, and stamps (perf_counter_ns) of the last one
    R_SEND_NS,
    R_TX_NS,
    R_SEND_ERRNO,  # ... the last failed send's errno (0: none)
    R_PEER_IP,  # ... the pinned robot's IPv4 address and port (-1: none)
    R_PEER_PORT,
    R_STEP_NS,  # ... when its last steady step was done (perf_counter_ns)
    N_REGISTERS,
) = range(26)
# what a steady message is answered with
REPLY_NONE, REPLY_HEADER, REPLY_IPO, REPLY_TARGET, REPLY_HELD = range(5)
# FriSession.clock: the robot's time stamp of the last message (s), 1.0 if it had one
C_STAMP, C_HAS_STAMP = range(2)


def _register(index: int, doc: str, *, none: bool = False) -> property:
    """An int attribute over ``registers[index]`` (``none``: -1 reads as None)."""
    if none:

        def get(self: FriSession) -> int | None:
            v = int(self.registers[index])
            return None if v < 0 else v

        def put(self: FriSession, value: int | None) -> None:
            self.registers[index] = -1 if value is None else value

    else:

        def get(self: FriSession) -> int:  # type: ignore[misc]
            return int(self.registers[index])

        def put(self: FriSession, value: int) -> None:  # type: ignore[misc]
            self.registers[index] = value

    return property(get, put, doc=doc)


@dataclass(frozen=True)
class SessionFault:
    kind: FaultKind
    message: str


class FriSession:
    last_sequence = _register(R_LAST_SEQ, "the stream's sequence counter", none=True)
    _candidate = _register(R_CANDIDATE, "an out-of-stream counter", none=True)
    lost_packets = _register(R_LOST, "gaps in the robot's counter")
    received = _register(R_RECEIVED, "messages taken as cycles")
    replies = _register(R_REPLIES, "replies decided")
    _since_reply = _register(R_SINCE_REPLY, "messages since the last reply")
    _reply_sequence = _register(R_REPLY_SEQ, "our next reply's sequence counter")
    receive_multiplier = _register(R_MULTIPLIER, "the robot's receive multiplier")
    window = _register(R_WINDOW, "counter steps that still count as the next cycle")
    _history_n = _register(R_HISTORY_N, "commands in the history (≤ 3)")

    def __init__(self, n_joints: int, *, period: float = 0.005, window: int = 8):
        self.n_joints = n_joints
        self.period = period
        self.registers = np.zeros(N_REGISTERS, dtype=np.int64)
        self.registers[[R_LAST_SEQ, R_CANDIDATE, R_STEADY_LAYOUT, R_PEER_IP, R_PEER_PORT]] = -1
        self.clock = np.zeros(2)
        self.window = max(1, int(window))  # counter steps that still count as the next cycle
        self.state = SessionState.IDLE
        self.quality = Quality.POOR
        self.duplicates = 0
        self.stale = 0  # older than the stream (reordered, delayed)
        self.out_of_window = 0  # far ahead of the stream (forged, or a restarted counter)
        self.resyncs = 0  # times the stream was taken up again from a new counter
        self.operation_mode: OperationMode | None = None
        self.safety_state: SafetyState | None = None
        self.target = np.zeros(n_joints)
        self.measured = np.zeros(n_joints)
        self.measured_fresh = False
        self.ipo = np.zeros(n_joints)
        self.has_ipo = False
        self.receive_multiplier = 1
        self.send_period_ms: int | None = None
        self.client_command_mode: ClientCommandMode | None = None
        self.overlay_type: OverlayType | None = None
        self.fresh = False  # the last message was a new cycle (not a duplicate or stale)
        # the last three commands (newest first), for the brake's starting state
        self._history = np.zeros((3, n_joints))
        self.brake: Brake | None = None
        self.braking = False  # continuing the last command to standstill
        self._holding = False  # at standstill after braking: the hold position is sent
        self._moved = False  # this COMMANDING_ACTIVE phase carried our commands
        self._command = Command(0, 0)
        self._position = np.zeros(n_joints)

    @property
    def commanding(self) -> bool:
        """True while our target is being sent."""
        return bool(self.registers[R_COMMANDING])

    @commanding.setter
    def commanding(self, value: bool) -> None:
        self.registers[R_COMMANDING] = bool(value)

    @property
    def timestamp(self) -> float | None:
        """The robot's clock of the last message, s (None: it sent none)."""
        c = self.clock
        return float(c[C_STAMP]) if c[C_HAS_STAMP] else None

    @timestamp.setter
    def timestamp(self, value: float | None) -> None:
        self.clock[C_STAMP] = 0.0 if value is None else value
        self.clock[C_HAS_STAMP] = value is not None

    def steady_reply(self) -> int:
        """What :meth:`reply` answers the next message with if nothing changes (REPLY_*):
        for the compiled cycle, after this class judged a message steady."""
        state = self.state
        if state == SessionState.IDLE:
            return REPLY_NONE
        if state == SessionState.COMMANDING_WAIT:
            return REPLY_IPO if self.has_ipo else REPLY_NONE
        if state == SessionState.COMMANDING_ACTIVE:
            if self.commanding:
                return REPLY_TARGET
            if self.braking or self._holding:
                return REPLY_HELD
            return REPLY_NONE if not self.has_ipo or self._moved else REPLY_IPO
        return REPLY_HEADER

    # -- limits and the commanded history ---------------------------------------------

    def limit_motion(
        self, velocity: FloatArray, acceleration: FloatArray, jerk: FloatArray
    ) -> None:
        """The motion filter's limits: the brake to standstill stays within them."""
        self.brake = Brake(self.period, velocity, acceleration, jerk)

    def start_commanding(self) -> None:
        """The loop takes over from the measured position (activation)."""
        self.target[:] = self.measured
        self._history[:] = self.measured
        self._history_n = 1
        self.commanding = True
        self.braking = self._holding = False
        self._moved = True
        self.registers[R_STEADY_LAYOUT] = -1  # the reply changes: the next message is judged

    def command(self, q: FloatArray) -> None:
        """This cycle's target while commanding."""
        self.target[:] = q
        h = self._history
        h[2] = h[1]
        h[1] = h[0]
        h[0] = q
        self._history_n = min(self._history_n + 1, 3)

    def stop_commanding(self) -> None:
        """The loop stops commanding (fault, disarm): brake from the last command."""
        if not self.commanding:
            return
        self.commanding = False
        self.registers[R_STEADY_LAYOUT] = -1  # braking: every message is judged here
        brake = self.brake
        if brake is None or self.state != SessionState.COMMANDING_ACTIVE:
            self._holding = self.state == SessionState.COMMANDING_ACTIVE
            self._position[:] = self.target
            return
        h, dt = self._history, self.period
        qd = (h[0] - h[1]) / dt if self._history_n >= 2 else np.zeros(self.n_joints)
        qdd = (
            (h[0] - 2.0 * h[1] + h[2]) / (dt * dt)
            if self._history_n >= 3
            else np.zeros(self.n_joints)
        )
        brake.start(h[0], qd, qdd)
        self._position[:] = h[0]
        self.braking = brake.active
        self._holding = not brake.active

    # -- per message ---------------------------------------------------------------------

    def _judge(self, sequence: int) -> bool:
        """True if the message is this cycle's; counts duplicates, stale and lost ones."""
        last = self.last_sequence
        if last is None:
            self.last_sequence = sequence
            return True
        ahead = (sequence - last) & 0xFFFFFFFF
        if ahead == 0:
            self.duplicates += 1
            return False
        if ahead <= self.window:
            self.lost_packets += ahead - 1
            self.last_sequence = sequence
            self._candidate = None
            return True
        if self._candidate is not None and sequence == (self._candidate + 1) & 0xFFFFFFFF:
            self.resyncs += 1  # two in a row continue it: this is the robot's counter now
            self.last_sequence = sequence
            self._candidate = None
            return True
        self._candidate = sequence
        if ahead > 0x7FFFFFFF:
            self.stale += 1
        else:
            self.out_of_window += 1
        return False

    def observe(self, msg: Monitoring) -> list[SessionFault]:
        """Take one monitoring message; sets :attr:`fresh` and returns the faults it shows."""
        faults: list[SessionFault] = []
        self.fresh = self._judge(msg.sequence)
        if not self.fresh:
            return faults
        self.received += 1
        self._since_reply += 1
        if msg.receive_multiplier:
            self.receive_multiplier = max(1, int(msg.receive_multiplier))
        self.send_period_ms = msg.send_period_ms
        previous = self.state
        self.state = msg.session_state
        self.quality = msg.quality
        self.timestamp = (
            None if msg.timestamp is None else msg.timestamp[0] + msg.timestamp[1] * 1e-9
        )
        if msg.measured_q is None or msg.measured_q.size != self.n_joints:
            got = "none" if msg.measured_q is None else f"{msg.measured_q.size} values"
            faults.append(
                SessionFault(
                    FaultKind.PROTOCOL,
                    f"measuredJointPosition: {got} for a robot of {self.n_joints} joints",
                )
            )
            self.measured_fresh = False  # the state sample keeps the last whole message
        else:
            self.measured[:] = msg.measured_q
            self.measured_fresh = True
        commanding_state = self.state in COMMANDING
        self.has_ipo = msg.ipo_q is not None and msg.ipo_q.size == self.n_joints
        if self.has_ipo:
            self.ipo[:] = msg.ipo_q  # type: ignore[index]
        elif commanding_state:
            faults.append(
                SessionFault(
                    FaultKind.PROTOCOL,
                    f"no IPO jointPosition for {self.n_joints} joints in {self.state.name}",
                )
            )
        if commanding_state and previous not in COMMANDING:
            self.client_command_mode = msg.client_command_mode
            self.overlay_type = msg.overlay_type
            refusal = self.refusal()
            if refusal is not None:
                faults.append(SessionFault(FaultKind.PROTOCOL, refusal))
        if self.state != SessionState.COMMANDING_ACTIVE:
            self.braking = self._holding = self._moved = False  # the robot ended our overlay
        if msg.operation_mode is not None:
            if self.operation_mode is not None and msg.operation_mode != self.operation_mode:
                faults.append(
                    SessionFault(
                        FaultKind.MODE_CHANGE,
                        f"operation mode {self.operation_mode.name} → {msg.operation_mode.name}",
                    )
                )
            self.operation_mode = msg.operation_mode
        if msg.safety_state is not None:
            self.safety_state = msg.safety_state
            if msg.safety_state != SafetyState.NORMAL_OPERATION:
                faults.append(
                    SessionFault(
                        FaultKind.ROBOT_SAFETY, f"robot safety state {msg.safety_state.name}"
                    )
                )
        if self.commanding:
            if (
                previous == SessionState.COMMANDING_ACTIVE
                and self.state != SessionState.COMMANDING_ACTIVE
            ):
                faults.append(
                    SessionFault(
                        FaultKind.PROTOCOL, f"robot left COMMANDING_ACTIVE for {self.state.name}"
                    )
                )
            if self.quality < Quality.GOOD:
                faults.append(
                    SessionFault(
                        FaultKind.PROTOCOL,
                        f"connection quality {self.quality.name} while commanding",
                    )
                )
        return faults

    def refusal(self) -> str | None:
        """Why this joint-position client cannot serve the robot's commanding session."""
        mode, overlay = self.client_command_mode, self.overlay_type
        if mode not in ACCEPTED_COMMAND_MODES:
            return (
                f"the robot asks for {mode.name} commands (clientCommandMode); this client "  # type: ignore[union-attr]
                "sends joint positions: start the overlay with ClientCommandMode.POSITION"
            )
        if overlay not in ACCEPTED_OVERLAYS:
            return (
                f"the robot opened a {overlay.name} overlay (overlayType); this client "  # type: ignore[union-attr]
                "commands joints: start an FRIJointOverlay"
            )
        return None

    def reply(self) -> Command | None:
        """The answer to the last fresh message, or None (not this one, IDLE, nothing to send).

        The returned command is reused by the next call.
        """
        if not self.fresh:
            return None
        if self.braking:  # one step per robot cycle, replied or not
            self._position[:] = self.brake.step()  # type: ignore[union-attr]
            if not self.brake.active:  # type: ignore[union-attr]
                self.braking, self._holding = False, True
        if self._since_reply < self.receive_multiplier:
            return None
        self._since_reply = 0
        if self.state == SessionState.IDLE:
            return None
        cmd = self._command
        cmd.joint_position = None
        if self.state == SessionState.COMMANDING_WAIT:
            if not self.has_ipo:
                return None  # nothing the robot asked to synchronise to (a PROTOCOL fault)
            self._position[:] = self.ipo  # the robot synchronises to us
            cmd.joint_position = self._position
        elif self.state == SessionState.COMMANDING_ACTIVE:
            if self.commanding:
                self._position[:] = self.target
            elif not (self.braking or self._holding):
                if not self.has_ipo or self._moved:
                    return None
                self._position[:] = self.ipo  # never moved by us: the IPO path is ours
            cmd.joint_position = self._position
        cmd.sequence = self._reply_sequence
        cmd.reflected = self.last_sequence  # type: ignore[assignment]
        self._reply_sequence = (self._reply_sequence + 1) & 0xFFFFFFFF
        self.replies += 1
        return cmd

    def on_monitoring(self, msg: Monitoring) -> tuple[Command | None, list[SessionFault]]:
        """:meth:`observe` then :meth:`reply`, for callers that act on faults afterwards."""
        faults = self.observe(msg)
        return self.reply(), faults
