"""The FRI client's per-message logic, free of sockets (so it can be tested alone).

For each monitoring message: check the robot's sequence (gaps = lost
packets), follow the session state, raise typed faults, and say what to
answer — nothing in IDLE, a bare header while monitoring, the IPO position
in COMMANDING_WAIT, our target in COMMANDING_ACTIVE — only on every
``receiveMultiplier``-th message, with our own sequence counter and the
robot's counter reflected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coachd.drivers.base import FaultKind
from coachd.drivers.kuka_fri.messages import (
    Command,
    Monitoring,
    OperationMode,
    Quality,
    SafetyState,
    SessionState,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SessionFault:
    kind: FaultKind
    message: str


class FriSession:
    def __init__(self, n_joints: int):
        self.n_joints = n_joints
        self.state = SessionState.IDLE
        self.quality = Quality.POOR
        self.last_sequence: int | None = None
        self.lost_packets = 0
        self.received = 0
        self.replies = 0
        self._reply_sequence = 0
        self.operation_mode: OperationMode | None = None
        self.safety_state: SafetyState | None = None
        self.commanding = False  # True while our target is being sent
        self.target = np.zeros(n_joints)
        self.measured = np.zeros(n_joints)
        self.ipo = np.zeros(n_joints)
        self.receive_multiplier = 1
        self.fresh = False  # the last message was a new cycle (not a duplicate or stale)
        self.timestamp: float | None = None  # the robot's clock, seconds
        self.duplicates = 0
        self.stale = 0

    def on_monitoring(self, msg: Monitoring) -> tuple[Command | None, list[SessionFault]]:
        faults: list[SessionFault] = []
        self.fresh = False
        if self.last_sequence is not None:
            gap = (msg.sequence - self.last_sequence) & 0xFFFFFFFF
            if gap == 0:
                self.duplicates += 1
                return None, faults  # a duplicate: already answered
            if gap > 0x7FFFFFFF:
                self.stale += 1
                return None, faults  # older than the last one (reordered): ignore it
            self.lost_packets += gap - 1
        self.fresh = True
        self.last_sequence = msg.sequence
        self.received += 1
        if msg.receive_multiplier:
            self.receive_multiplier = max(1, int(msg.receive_multiplier))

        previous = self.state
        self.state = msg.session_state
        self.quality = msg.quality
        if msg.timestamp is not None:
            self.timestamp = msg.timestamp[0] + msg.timestamp[1] * 1e-9
        if msg.measured_q is not None and msg.measured_q.size == self.n_joints:
            self.measured[:] = msg.measured_q
        if msg.ipo_q is not None and msg.ipo_q.size == self.n_joints:
            self.ipo[:] = msg.ipo_q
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

        if self.state == SessionState.IDLE:
            return None, faults
        if (self.received - 1) % self.receive_multiplier:
            return None, faults
        cmd = Command(self._reply_sequence, msg.sequence)
        if self.state == SessionState.COMMANDING_WAIT:
            cmd.joint_position = self.ipo.copy()  # the robot synchronises to us
        elif self.state == SessionState.COMMANDING_ACTIVE:
            cmd.joint_position = (self.target if self.commanding else self.ipo).copy()
        self._reply_sequence = (self._reply_sequence + 1) & 0xFFFFFFFF
        self.replies += 1
        return cmd, faults
