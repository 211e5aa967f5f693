"""The robot side of FRI over real UDP: ``coachd emulate fri``.

It behaves like the KUKA controller as seen from a client: it sends a
monitoring message every ``send_period`` ms (it is the clock), walks a
scripted session (MONITORING_WAIT → MONITORING_READY → COMMANDING_WAIT →
COMMANDING_ACTIVE → MONITORING_READY → IDLE: a robot application opening
FRI starts in MONITORING_WAIT), keeps the IPO path (the robot-side
position, held) apart from the client's command, lets the measured joints
follow the command with a first-order lag, reflects the client's sequence
counter and (FRI 1.x) reports the commanded position, grades the connection
quality from reply latency and misses (and ends commanding below GOOD), and
injects faults on a schedule: drop, forge (a datagram with a counter far
ahead from the robot's address), foreign (one from another address), delay,
duplicate, reorder, corrupt, poor quality, safety stop, T1/AUT switch,
session end.

Like the controller's own monitoring, it treats a commanded joint step
larger than the joint's velocity limit times the time since the previous
command as a robot-side fault: logged, counted, not applied, and the
overlay ends. At the end it prints a JSON report.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal
import socket
import struct
import sys
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from coachd.drivers.kuka_fri.driver import tune_socket
from coachd.drivers.kuka_fri.messages import (
    ClientCommandMode,
    ControlMode,
    DriveState,
    FriDecodeError,
    FriVersion,
    Monitoring,
    OperationMode,
    OverlayType,
    Quality,
    SafetyState,
    SessionState,
    decode_command,
    encode_monitoring,
)

# the kernel's receive time stamp of each datagram (Linux SO_TIMESTAMPNS = SCM_TIMESTAMPNS)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@ll")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)

FAULT_KINDS = (
    "drop",
    "forge",
    "foreign",
    "delay",
    "duplicate",
    "reorder",
    "corrupt",
    "poor",
    "safety_stop",
    "t1",
    "end",
)


@dataclass(frozen=True)
class FaultSpec:
    """``kind`` from ``at`` seconds for ``duration`` seconds (0 = one message / one event)."""

    kind: str
    at: float
    duration: float = 0.0

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """``kind@t`` or ``kind@t+duration``, e.g. ``drop@2.0+0.05``."""
        try:
            kind, rest = text.split("@")
            at, _, dur = rest.partition("+")
            spec = cls(kind, float(at), float(dur) if dur else 0.0)
        except ValueError:
            raise SystemExit(f"bad --fault {text!r}: use kind@t[+duration]") from None
        if kind not in FAULT_KINDS:
            raise SystemExit(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        return spec

    def active(self, t: float, period: float, skipped: int = 0) -> bool:
        """Whether the tick at ``t`` carries the fault; with ``skipped`` ticks left out just
        before it (the emulator woke late), whether any of them would have: a one-message
        fault scheduled on a skipped tick lands on the next one sent, not nowhere."""
        eps = 1e-6 * period
        first = t - skipped * period
        return self.at - eps <= t and first < self.at + max(self.duration, period) - eps


@dataclass
class EmulatorConfig:
    client: tuple[str, int] = ("127.0.0.1", 30200)
    bind: tuple[str, int] = ("127.0.0.1", 0)
    send_period_ms: int = 5
    receive_multiplier: int = 1
    version: FriVersion = FriVersion.V1
    n_joints: int = 7
    initial_q: tuple[float, ...] = (0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0)
    tau: float = 0.005  # first-order lag of the measured joints, s
    # (state, seconds); COMMANDING_ACTIVE's duration is ``active`` seconds
    idle_before: float = 0.0  # IDLE before MONITORING_WAIT (KUKA's example client exits on it)
    idle: float = 0.2  # IDLE at the end, before the emulator stops
    monitoring: float = 0.3
    commanding_wait: float = 0.1
    active: float = 2.0
    faults: list[FaultSpec] = field(default_factory=list)
    late_after: float = 2.0  # periods after which a reply counts as lost
    samples: bool = False  # keep every commanded sample (memory: 10 min at 1 ms is 600,000)
    # a person hand-guiding the arm on the robot side while FRI only monitors: from
    # hand_guide_at s on, the joints move by hand_guide rad (min-jerk, hand_guide_seconds)
    hand_guide: tuple[float, ...] | None = None
    hand_guide_at: float = 0.5
    hand_guide_seconds: float = 1.0
    # the LBR iiwa 14's joint speed limits, rad/s: a larger commanded step is a robot fault
    max_joint_speed: tuple[float, ...] = (
        1.48353,
        1.48353,
        1.745329,
        1.308997,
        2.268928,
        2.356194,
        2.356194,
    )


@dataclass
class Report:
    sent: int = 0
    expected_replies: int = 0
    replies: int = 0
    missed_replies: int = 0
    missed_while_commanding: int = 0
    missed_seqs: list[tuple[int, str]] = field(default_factory=list)
    bad_replies: int = 0
    wrong_reflection: int = 0
    latencies_us: list[float] = field(default_factory=list)
    states: list[tuple[float, str]] = field(default_factory=list)
    final_q: list[float] = field(default_factory=list)
    commanded_samples: list[tuple[float, list[float]]] = field(default_factory=list)
    step_faults: int = 0  # commands rejected for a step beyond the velocity limit
    max_step_of_limit: float = 0.0  # largest commanded step / (speed limit × time), any joint
    forged_sent: int = 0
    foreign_sent: int = 0
    foreign_replies: int = 0  # replies that went to the foreign sender
    forged_replies: int = 0  # replies reflecting a forged or foreign message's counter
    # the robot's own timing: the longest time between two monitoring messages, and how
    # many were sent more than one period late (this process descheduled, not the client)
    max_send_gap_ms: float = 0.0
    late_sends: int = 0
    # ticks this process woke too late to send: skipped, as a controller keeping its own
    # clock would (the counter and the time stamp move on; never sent back to back later)
    skipped_ticks: int = 0
    ended_by: str | None = None  # why the robot ended commanding early (quality, safety)
    # replies that arrived a send period or more after their message was sent: (message's
    # sequence, latency µs, sent at on CLOCK_MONOTONIC s), the first 1000 — so a benchmark
    # can find each one in the client's own record (by sequence) and the host's (by time)
    late_replies: list[tuple[int, float, float]] = field(default_factory=list)
    late_reply_count: int = 0
    # replies never taken while commanding (counted lost): (message's sequence, sent at,
    # CLOCK_MONOTONIC s)
    lost_replies: list[tuple[int, float]] = field(default_factory=list)

    def summary(self) -> dict:
        lat = np.array(self.latencies_us) if self.latencies_us else np.array([np.nan])
        return {
            "sent": self.sent,
            "expected_replies": self.expected_replies,
            "replies": self.replies,
            "missed_replies": self.missed_replies,
            "missed_while_commanding": self.missed_while_commanding,
            "missed_seqs": self.missed_seqs,
            "bad_replies": self.bad_replies,
            "wrong_reflection": self.wrong_reflection,
            "latency_us": {
                "p50": float(np.percentile(lat, 50)),
                "p99": float(np.percentile(lat, 99)),
                "max": float(np.max(lat)),
            },
            "states": self.states,
            "final_q": self.final_q,
            "step_faults": self.step_faults,
            "max_step_of_limit": self.max_step_of_limit,
            "forged_sent": self.forged_sent,
            "foreign_sent": self.foreign_sent,
            "foreign_replies": self.foreign_replies,
            "forged_replies": self.forged_replies,
            "max_send_gap_ms": round(self.max_send_gap_ms, 3),
            "late_sends": self.late_sends,
            "skipped_ticks": self.skipped_ticks,
            "ended_by": self.ended_by,
            "late_replies": self.late_replies,
            "late_reply_count": self.late_reply_count,
            "lost_replies": self.lost_replies,
        }


class FriRobotEmulator:
    def __init__(self, config: EmulatorConfig):
        self.cfg = config
        self.period = config.send_period_ms / 1000.0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(config.bind)
        self.sock.setblocking(False)  # replies are taken at the next tick, never waited for
        # the controller's socket as the driver sets its own: first in our queues, DSCP EF
        self.socket_notes = tune_socket(self.sock)
        # a reply's latency is when it arrived (the kernel's stamp), not when this process
        # got round to reading it: a descheduled emulator must not grade the client down
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self._kernel_stamps = True
        except OSError:
            self._kernel_stamps = False
        self._stranger: socket.socket | None = None  # the "foreign" sender, made when needed
        self._forged: set[int] = set()  # counters of the forged and foreign messages
        self.report = Report()
        n = config.n_joints
        self.q = np.array(config.initial_q[:n], dtype=float)
        self.q_cmd = self.q.copy()
        self.ipo = self.q.copy()
        self.state = SessionState.IDLE
        self.quality = Quality.EXCELLENT
        self.mode = OperationMode.AUTOMATIC
        self.safety = SafetyState.NORMAL_OPERATION
        self.seq = 0
        self.client_seq = 0  # the client's last sequence counter: reflected back
        self._last_command_seq: int | None = None  # robot sequence the last command answered
        self._speed = np.asarray(config.max_joint_speed[:n], dtype=float)
        self._sent_at: dict[int, float] = {}
        self._awaiting: deque[tuple[int, float]] = deque()  # (seq, deadline) of expected replies
        self._recent: deque[tuple[bool, float]] = deque(maxlen=20)  # (missed, latency s)
        self._held: list[tuple[float, bytes]] = []  # delayed datagrams: (release time, bytes)
        self._reorder: bytes | None = None
        self._ended = False
        self._aborted = False  # commanding ended by quality or safety: not restarted
        self._skipped = 0  # ticks skipped right before the current one (woken late)
        self.stop_requested = False  # SIGTERM / SIGINT: end the script now, report as usual

    # -- the session script ---------------------------------------------------------

    def _scripted_state(self, t: float) -> SessionState:
        c = self.cfg
        marks = [
            (c.idle_before, SessionState.IDLE),
            (c.monitoring / 2, SessionState.MONITORING_WAIT),
            (c.monitoring / 2, SessionState.MONITORING_READY),
            (c.commanding_wait, SessionState.COMMANDING_WAIT),
            (c.active, SessionState.COMMANDING_ACTIVE),
            (c.monitoring, SessionState.MONITORING_READY),
            (c.idle, SessionState.IDLE),
        ]
        acc = 0.0
        for dur, state in marks:
            acc += dur
            if t < acc:
                return state
        self._ended = True
        return SessionState.IDLE

    def script_length(self) -> float:
        c = self.cfg
        return c.idle_before + c.idle + 2 * c.monitoring + c.commanding_wait + c.active

    def _transition(self, t: float) -> None:
        wanted = self._scripted_state(t)
        if any(f.kind == "end" and f.at <= t for f in self.cfg.faults):
            wanted = SessionState.IDLE
        commanding = (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)
        if self.state in commanding and (
            self.quality < Quality.GOOD or self.safety != SafetyState.NORMAL_OPERATION
        ):
            wanted = SessionState.MONITORING_READY  # the robot ends commanding
            if not self._aborted:
                self._aborted = True
                self.report.ended_by = self._why_ended(t)
                print(f"robot: commanding ended: {self.report.ended_by}", file=sys.stderr)
        if self._aborted and wanted in commanding:
            wanted = SessionState.MONITORING_READY  # no restart within this script
        if (
            wanted == SessionState.COMMANDING_ACTIVE
            and self.state == SessionState.COMMANDING_WAIT
            and self.quality < Quality.GOOD
        ):
            wanted = SessionState.COMMANDING_WAIT  # a robot starts commanding only when GOOD
        if wanted == SessionState.COMMANDING_WAIT and self.state != wanted:
            self.ipo[:] = self.q  # the robot-side path: hold where we are
            self.q_cmd[:] = self.ipo
            self._last_command_seq = None
        if wanted != self.state:
            self.report.states.append((round(t, 4), wanted.name))
            self.state = wanted

    def _why_ended(self, t: float) -> str:
        if self.safety != SafetyState.NORMAL_OPERATION:
            return f"t={t:.3f} s: safety state {self.safety.name}"
        misses = sum(1 for missed, _ in self._recent if missed)
        worst = max((lat for missed, lat in self._recent if not missed), default=0.0)
        return (
            f"t={t:.3f} s: quality {self.quality.name} ({misses} of the last "
            f"{len(self._recent)} replies lost, the slowest {worst * 1e3:.2f} ms)"
        )

    # -- quality ---------------------------------------------------------------------

    def _grade(self, t: float) -> None:
        if any(
            f.kind == "poor" and f.active(t, self.period, self._skipped) for f in self.cfg.faults
        ):
            self.quality = Quality.POOR
            return
        # Our model of the controller's grading (KUKA's exact rule is not public): over
        # the last 20 expected replies, EXCELLENT = none lost and all within half a
        # period; GOOD = at most one lost and all within two periods; FAIR = ≤ 3 lost.
        misses = sum(1 for missed, _ in self._recent if missed)
        worst = max((lat for missed, lat in self._recent if not missed), default=0.0)
        if misses == 0 and worst < 0.5 * self.period:
            self.quality = Quality.EXCELLENT
        elif misses <= 1 and worst < self.cfg.late_after * self.period:
            self.quality = Quality.GOOD
        elif misses <= 3:
            self.quality = Quality.FAIR
        else:
            self.quality = Quality.POOR

    # -- one cycle -------------------------------------------------------------------

    def _monitoring(self, t: float) -> Monitoring:
        commanding = self.state in (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)
        n = self.cfg.n_joints
        return Monitoring(
            sequence=self.seq,
            reflected=self.client_seq,
            session_state=self.state,
            quality=self.quality,
            send_period_ms=self.cfg.send_period_ms,
            receive_multiplier=self.cfg.receive_multiplier,
            n_joints=n,
            safety_state=self.safety,
            operation_mode=self.mode,
            control_mode=ControlMode.POSITION,
            drive_states=(DriveState.ACTIVE,) * n,
            measured_q=self.q.copy(),
            measured_torque=np.zeros(n),
            external_torque=np.zeros(n),
            commanded_q=(self.q_cmd if commanding else self.q).copy(),
            ipo_q=self.ipo.copy() if commanding else None,
            client_command_mode=ClientCommandMode.POSITION if commanding else None,
            overlay_type=OverlayType.JOINT if commanding else None,
            timestamp=(int(t), int((t % 1.0) * 1e9)),
        )

    def _emit(self, t: float, data: bytes) -> None:
        faults = [f for f in self.cfg.faults if f.active(t, self.period, self._skipped)]
        kinds = {f.kind for f in faults}
        if "drop" in kinds:
            return
        if "forge" in kinds or "foreign" in kinds:
            self._send_strangers(t, "forge" in kinds, "foreign" in kinds)
        if "corrupt" in kinds:
            if self.cfg.version.framed:  # a flipped bit: the CRC-32 catches it
                flipped = bytearray(data)
                flipped[len(flipped) // 2] ^= 0x01
                data = bytes(flipped)
            else:  # no CRC before 2.7: a flipped bit in a double would pass, so truncate
                data = data[: len(data) // 2]
        if "delay" in kinds:
            self._held.append((time.monotonic() + 3 * self.period, data))
            return
        if "reorder" in kinds and self._reorder is None:
            self._reorder = data  # sent after the next one
            return
        self.sock.sendto(data, self.cfg.client)
        if "duplicate" in kinds:
            self.sock.sendto(data, self.cfg.client)
        if self._reorder is not None:
            self.sock.sendto(self._reorder, self.cfg.client)
            self._reorder = None

    def _send_strangers(self, t: float, forge: bool, foreign: bool) -> None:
        """A decodable monitoring message 2^20 counts ahead, the joints 0.1 rad off: from
        the robot's own address (forge) or from another one (foreign). A client that takes
        it jumps its counter past every genuine message, or reads a wrong position."""
        msg = self._monitoring(t)
        msg.sequence = (self.seq + (1 << 20)) & 0xFFFFFFFF
        self._forged.add(msg.sequence)
        msg.measured_q = msg.measured_q + 0.1  # type: ignore[operator]
        data = encode_monitoring(msg, self.cfg.version)
        if forge:
            self.sock.sendto(data, self.cfg.client)
            self.report.forged_sent += 1
        if foreign:
            if self._stranger is None:
                self._stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._stranger.bind((self.cfg.bind[0], 0))
                self._stranger.setblocking(False)
            self._stranger.sendto(data, self.cfg.client)
            self.report.foreign_sent += 1

    def _count_foreign_replies(self) -> None:
        if self._stranger is None:
            return
        while True:
            try:
                self._stranger.recvfrom(2048)
            except BlockingIOError:
                return
            self.report.foreign_replies += 1

    def _receive_until(self, deadline: float) -> None:
        """Sleep until ``deadline`` (releasing delayed datagrams on time), then take every
        reply that arrived meanwhile.

        A controller reads the client's reply at its next cycle; it is not woken by it.
        So the client's ``sendto`` never pays for waking this process (on one host that
        wake-up, across CPUs, is most of a loopback send), and a reply's latency is its
        kernel arrival stamp, whenever it is read — a descheduled emulator blames none of
        its own delay on the client.
        """
        while True:
            now = time.monotonic()
            for item in [h for h in self._held if h[0] <= now]:
                self._held.remove(item)
                self.sock.sendto(item[1], self.cfg.client)
            if now >= deadline:
                break
            time.sleep(min([deadline, *(h[0] for h in self._held)]) - now)
        while True:
            try:
                data, ancillary, _, _ = self.sock.recvmsg(2048, _ANCILLARY)
            except BlockingIOError:
                return
            self._take(data, self._arrival(ancillary))

    def _arrival(self, ancillary: list[tuple[int, int, bytes]]) -> float:
        """When the datagram arrived, on the monotonic clock (the kernel stamps it with the
        real-time clock); now, if it carries no stamp."""
        now = time.monotonic()
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                return min(now, now - (time.time() - (sec + nsec * 1e-9)))
        return now

    def _take(self, data: bytes, received: float) -> None:
        try:
            cmd = decode_command(data, self.cfg.version)
        except FriDecodeError:
            self.report.bad_replies += 1
            return
        sent = self._sent_at.pop(cmd.reflected, None)
        if cmd.reflected in self._forged:
            self.report.forged_replies += 1
            return
        if sent is None:
            self.report.wrong_reflection += 1
            return
        self.report.replies += 1
        self.client_seq = cmd.sequence
        latency = received - sent
        self.report.latencies_us.append(latency * 1e6)
        if latency >= self.period:
            self.report.late_reply_count += 1
            if len(self.report.late_replies) < 1000:
                self.report.late_replies.append((cmd.reflected, latency * 1e6, sent))
        for k, (seq, _) in enumerate(self._awaiting):
            if seq == cmd.reflected:
                del self._awaiting[k]
                break
        self._recent.append((False, latency))
        if (
            self.state == SessionState.COMMANDING_ACTIVE
            and cmd.joint_position is not None
            and cmd.joint_position.size == self.cfg.n_joints
            and not self._aborted
        ):
            self._command(cmd.joint_position, cmd.reflected)

    def _command(self, q: np.ndarray, reflected: int) -> None:
        """Take a commanded position, as the controller's monitoring would: a step larger
        than each joint's speed limit over the time since the last command is a fault."""
        cycles = 1
        if self._last_command_seq is not None:
            cycles = max(1, (reflected - self._last_command_seq) & 0xFFFFFFFF)
        self._last_command_seq = reflected
        step_of_limit = float(np.max(np.abs(q - self.q_cmd) / (self._speed * self.period * cycles)))
        self.report.max_step_of_limit = max(self.report.max_step_of_limit, step_of_limit)
        if step_of_limit > 1.0 + 1e-9:
            self.report.step_faults += 1
            print(
                f"robot fault: commanded step {step_of_limit:.2f}× the joint speed limit "
                f"(reply to message {reflected}); overlay ended",
                file=sys.stderr,
            )
            self._aborted = True  # the robot stops and ends commanding
            return
        self.q_cmd[:] = q

    def _expire(self, now: float) -> None:
        while self._awaiting and self._awaiting[0][1] < now:
            seq, _ = self._awaiting.popleft()
            sent = self._sent_at.pop(seq, None)
            self.report.missed_replies += 1
            if len(self.report.missed_seqs) < 100:
                self.report.missed_seqs.append((seq, self.state.name))
            if self.state in (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE):
                self.report.missed_while_commanding += 1
                if sent is not None and len(self.report.lost_replies) < 1000:
                    self.report.lost_replies.append((seq, sent))
            self._recent.append((True, 0.0))

    def _hand_guided(self, t: float) -> np.ndarray:
        """Where the person's hand has moved the joints by ``t`` (monitoring only)."""
        c = self.cfg
        assert c.hand_guide is not None
        u = min(max((t - c.hand_guide_at) / c.hand_guide_seconds, 0.0), 1.0)
        start = np.array(c.initial_q[: c.n_joints], dtype=float)
        return start + np.asarray(c.hand_guide, float) * (10 - 15 * u + 6 * u * u) * u**3

    def run(self, extra: float = 0.0) -> Report:
        """Send one monitoring message per tick of our own clock until the script ends.

        The clock is the controller's: tick ``i`` is due at ``start + i × period``. A
        process that wakes more than a period late (descheduled on a loaded host)
        skips the ticks it missed — their sequence numbers and time stamps are gone,
        as if lost on the wire, and the joints move on over the skipped time — and
        sends the current tick: never the missed ones back to back, which a real
        controller (hard real-time, its own clock) never does and which would hand the
        client a burst of cycles with no time between them.
        """
        # a controller never pauses to collect garbage: everything so far is frozen, and
        # what a tick allocates is freed by reference counting (no cycles)
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            return self._run(extra)
        finally:
            gc.enable()

    def _run(self, extra: float) -> Report:
        start = time.monotonic()
        total = self.script_length() + extra
        i = 0
        sent_ticks = 0  # ticks sent (or dropped by a fault hook): the multiplier's phase
        last_send = start
        while True:
            t = i * self.period  # the tick's nominal time: exact, so fault windows are hit
            if t > total or self.stop_requested:
                break
            for f in self.cfg.faults:
                if f.kind == "safety_stop" and f.active(t, self.period, self._skipped):
                    self.safety = SafetyState.SAFETY_STOP_LEVEL_1
                if f.kind == "t1" and f.at <= t:
                    self.mode = OperationMode.T1
            self._grade(t)
            self._transition(t)
            target = self.q_cmd if self.state == SessionState.COMMANDING_ACTIVE else self.ipo
            if self.state not in (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE):
                target = self.q if self.cfg.hand_guide is None else self._hand_guided(t)
            # the lag over the time since the last tick sent (more than one after a skip)
            alpha = 1.0 - math.exp(-(self._skipped + 1) * self.period / self.cfg.tau)
            self.q += alpha * (target - self.q)
            data = encode_monitoring(self._monitoring(t), self.cfg.version)
            now = time.monotonic()
            if i:
                gap = now - last_send
                self.report.max_send_gap_ms = max(self.report.max_send_gap_ms, gap * 1e3)
                self.report.late_sends += now - (start + t) > self.period
            last_send = now
            self._emit(t, data)
            # the latency runs from the send (a process descheduled between reading the
            # clock and sending must not charge its own delay to the client)
            now = time.monotonic()
            # KUKA's phase: with receive multiplier N the client answers the Nth, 2Nth, …
            # message it receives (skipped ticks never reach it, so they do not count)
            sent_ticks += 1
            if self.state != SessionState.IDLE and sent_ticks % self.cfg.receive_multiplier == 0:
                self._sent_at[self.seq] = now
                # a reply later than ``late_after`` periods counts as lost
                self._awaiting.append((self.seq, now + self.cfg.late_after * self.period))
                self.report.expected_replies += 1
            self.report.sent += 1
            if self.cfg.samples and self.state == SessionState.COMMANDING_ACTIVE:
                self.report.commanded_samples.append((round(t, 5), self.q_cmd.tolist()))
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            i += 1
            self._receive_until(start + i * self.period)
            self._expire(time.monotonic())
            self._count_foreign_replies()
            # woken more than a period late: the ticks already past are skipped
            due = int((time.monotonic() - start) / self.period)
            self._skipped = max(0, due - i)
            if self._skipped:
                self.report.skipped_ticks += self._skipped
                i += self._skipped
                self.seq = (self.seq + self._skipped) & 0xFFFFFFFF
        self.report.final_q = self.q.tolist()
        self.sock.close()
        if self._stranger is not None:
            self._stranger.close()
        return self.report


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("fri", help="KUKA FRI robot side over UDP")
    p.add_argument("--client", default="127.0.0.1:30200", help="host:port of the FRI client")
    p.add_argument("--bind", default="127.0.0.1:0", help="host:port to send from")
    p.add_argument("--send-period", type=int, default=5, help="ms")
    p.add_argument("--receive-multiplier", type=int, default=1)
    p.add_argument("--version", default="1.x", choices=[v.value for v in FriVersion])
    p.add_argument("--active", type=float, default=2.0, help="seconds in COMMANDING_ACTIVE")
    p.add_argument(
        "--idle-before",
        type=float,
        default=0.0,
        help="s of IDLE before MONITORING_WAIT (a robot application opening FRI has none)",
    )
    p.add_argument("--idle", type=float, default=0.2, help="s of IDLE at the end")
    p.add_argument("--monitoring", type=float, default=0.3)
    p.add_argument("--tau", type=float, default=0.005, help="measured-joint lag, s")
    p.add_argument(
        "--initial-q",
        type=float,
        nargs=7,
        default=None,
        metavar="RAD",
        help="where the arm stands at the start (default: sim-iiwa's home)",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        help=f"kind@t[+duration]; kinds: {', '.join(FAULT_KINDS)}",
    )
    p.add_argument(
        "--hand-guide",
        type=float,
        nargs="+",
        default=None,
        metavar="RAD",
        help="while monitoring: a person moves each joint by RAD (a scripted hand)",
    )
    p.add_argument("--hand-guide-at", type=float, default=0.5, help="s: when the hand starts")
    p.add_argument("--hand-guide-seconds", type=float, default=1.0, help="s the push takes")
    p.add_argument("--samples", action="store_true", help="include commanded samples")
    p.add_argument(
        "--late-after",
        type=float,
        default=2.0,
        help="send periods after which a reply counts as lost (quality model)",
    )
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        help="SCHED_FIFO priority for the emulator (a real robot is real-time)",
    )
    p.add_argument(
        "--cpu",
        type=int,
        default=None,
        help="run on this CPU only (the robot is a machine of its own: off the client's CPU)",
    )
    p.set_defaults(func=main)


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(args: argparse.Namespace) -> int:
    cfg = EmulatorConfig(
        client=_addr(args.client),
        bind=_addr(args.bind),
        send_period_ms=args.send_period,
        receive_multiplier=args.receive_multiplier,
        version=FriVersion(args.version),
        active=args.active,
        idle=args.idle,
        idle_before=args.idle_before,
        monitoring=args.monitoring,
        tau=args.tau,
        faults=[FaultSpec.parse(f) for f in args.fault],
        late_after=args.late_after,
        samples=args.samples,
        hand_guide=tuple(args.hand_guide) if args.hand_guide else None,
        hand_guide_at=args.hand_guide_at,
        hand_guide_seconds=args.hand_guide_seconds,
    )
    if args.initial_q is not None:
        cfg = replace(cfg, initial_q=tuple(args.initial_q))
    notes: list[str] = []
    if args.cpu is not None:
        try:
            os.sched_setaffinity(0, {args.cpu})
            notes.append(f"CPU {args.cpu}")
        except OSError as exc:
            notes.append(f"CPU {args.cpu} refused ({exc.strerror}): any CPU")
    if args.realtime_priority is not None:
        from coachd.daemon.realtime import enable_realtime

        notes += enable_realtime(args.realtime_priority, lock_memory=False)
    emulator = FriRobotEmulator(cfg)

    def stop(signum: int, frame: object) -> None:  # a robot switched off still reports
        emulator.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    report = emulator.run()
    out = report.summary()
    out["scheduling"] = notes  # whether the robot side got real time (where permitted)
    out["socket_notes"] = emulator.socket_notes
    if args.samples:
        out["commanded_samples"] = report.commanded_samples
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0
