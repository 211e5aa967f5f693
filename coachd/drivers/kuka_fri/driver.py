"""KUKA LBR over FRI: a robot-clocked driver on a UDP socket.

``read`` blocks until the robot's next monitoring message (the robot is the
clock), decodes and checks it; ``write`` (active) or ``advance`` (inactive)
sends the one reply of this cycle. The reply goes to the address the robot
sends from. Activation is allowed only in COMMANDING_ACTIVE — the Java
application on the robot starts the overlay, not us — and it starts from
the measured position, so the first command never jumps.
"""

from __future__ import annotations

import socket
import time

import numpy as np
from numpy.typing import NDArray

from coachd.drivers.base import (
    Clocking,
    Driver,
    DriverError,
    DriverFault,
    FaultKind,
    JointState,
    Lifecycle,
    LifecycleError,
)
from coachd.drivers.kuka_fri.messages import (
    MAX_DATAGRAM,
    FriDecodeError,
    FriVersion,
    FriWrongMessageId,
    SessionState,
    decode_monitoring,
    encode_command,
)
from coachd.drivers.kuka_fri.session import FriSession

FloatArray = NDArray[np.float64]


class FriDriver(Driver):
    name = "kuka_fri"
    clocking = Clocking.ROBOT

    def __init__(
        self,
        n_joints: int = 7,
        period: float = 0.005,
        bind: str = "0.0.0.0",
        port: int = 30200,
        version: str | FriVersion = FriVersion.V1,
        timeout_periods: float = 5.0,
        connect_timeout: float = 10.0,
    ):
        super().__init__(n_joints, period)
        self.version = version if isinstance(version, FriVersion) else FriVersion(version)
        self.bind, self.port = bind, int(port)
        self.timeout = timeout_periods * period
        self.connect_timeout = connect_timeout
        self.session = FriSession(n_joints)
        self._sock: socket.socket | None = None
        self._robot: tuple[str, int] | None = None
        self._pending = None
        self._prev_q = np.zeros(n_joints)
        self._have_prev = False
        self._t0 = 0.0
        self._rx = bytearray(MAX_DATAGRAM + 64)

    # -- lifecycle ---------------------------------------------------------------

    def _on_configure(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.bind, self.port))
        self._sock = sock
        self._t0 = time.monotonic()
        sock.settimeout(self.connect_timeout)
        try:  # wait for the robot to start talking
            self._receive(JointState.zeros(self.n_joints), first=True)
        except DriverError:
            sock.close()
            self._sock = None
            raise
        sock.settimeout(self.timeout)

    def _on_activate(self) -> None:
        if self.session.state != SessionState.COMMANDING_ACTIVE:
            raise LifecycleError(
                f"kuka_fri: robot session is {self.session.state.name}; start the FRI overlay "
                "on the robot (COMMANDING_ACTIVE) before arming"
            )
        self.session.target[:] = self.session.measured
        self.session.commanding = True

    def _on_deactivate(self) -> None:
        self.session.commanding = False

    def _on_shutdown(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # -- per cycle ---------------------------------------------------------------

    def _receive(self, state: JointState, first: bool = False) -> None:
        assert self._sock is not None
        while True:
            try:
                n, addr = self._sock.recvfrom_into(self._rx)
            except TimeoutError:
                fault = DriverFault(
                    FaultKind.TIMEOUT,
                    f"no FRI message for {self._sock.gettimeout():.3f} s",
                    self._now(),
                )
                if first:
                    raise DriverError(f"kuka_fri: {fault.message} on port {self.port}") from None
                self.report(fault)
                return
            try:
                msg = decode_monitoring(bytes(self._rx[:n]), self.version)
            except FriDecodeError as exc:
                kind = (
                    FaultKind.PROTOCOL
                    if isinstance(exc, FriWrongMessageId)
                    else FaultKind.DECODE_ERROR
                )
                self.report(DriverFault(kind, str(exc), self._now()))
                continue  # wait for the next (good) one; the fault is latched
            self._robot = addr
            reply, faults = self.session.on_monitoring(msg)
            self.health.lost_packets = self.session.lost_packets
            for f in faults:
                self.report(DriverFault(f.kind, f.message, self._now()))
            if not self.session.fresh:
                continue  # a duplicate or stale packet: not a new cycle
            self._pending = reply
            break
        state.q[:] = self.session.measured
        if self._have_prev:
            np.subtract(state.q, self._prev_q, out=state.qd)
            state.qd /= self.period
        self._prev_q[:] = state.q
        self._have_prev = True
        state.t = self._now()

    def _now(self) -> float:
        """The robot's clock when it stamps its messages, else our receive time."""
        stamp = self.session.timestamp
        return stamp if stamp is not None else time.monotonic() - self._t0

    def read(self, state: JointState) -> None:
        if self._sock is None:
            raise LifecycleError("kuka_fri: read before configure")
        self._receive(state)

    def _send(self) -> None:
        reply, self._pending = self._pending, None
        if reply is None or self._robot is None or self._sock is None:
            return
        self._sock.sendto(encode_command(reply, self.version), self._robot)

    def write(self, q_command: FloatArray) -> None:
        if self.lifecycle is Lifecycle.ACTIVE:
            self.session.target[:] = q_command
            if (
                self._pending is not None
                and self._pending.joint_position is not None
                and self.session.state == SessionState.COMMANDING_ACTIVE
            ):
                self._pending.joint_position[:] = q_command
        self._send()

    def advance(self) -> None:
        """Inactive cycle: still answer the robot (header, or the IPO echo)."""
        self._send()
