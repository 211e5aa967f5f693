"""Universal Robots over RTDE, built on the ``ur-rtde`` package (work in progress, issue 10).

Self-clocked: the loop paces itself at the RTDE rate (500 Hz e-Series, 125 Hz
CB3). ``read`` takes the newest state the receive interface's thread holds;
``write`` sends ``servoJ`` (dt = the loop period, lookahead and gain from
the profile) and kicks the RTDE watchdog, so the robot stops if we go
silent. ``deactivate`` sends ``servoStop``. Faults are typed: connection
lost, script not running, protective stop, emergency stop, safety mode not
normal. Reconnection happens only on an explicit re-arm (a new configure).
"""

from __future__ import annotations

import contextlib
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
    LifecycleError,
)

FloatArray = NDArray[np.float64]

PLAYING = 2
PROTECTIVE_STOP_BIT = 1 << 2
EMERGENCY_STOP_BIT = 1 << 7
SAFETY_NORMAL = 1
REARM_WAIT = 2.0  # s a re-arm waits for the restarted script to show in the data stream


class URDriver(Driver):
    name = "ur_rtde"
    clocking = Clocking.SELF

    def __init__(
        self,
        n_joints: int = 6,
        period: float = 0.002,
        host: str = "127.0.0.1",
        lookahead: float = 0.1,
        gain: float = 300.0,
        watchdog_hz: float = 10.0,
        stale_timeout: float = 0.05,
    ):
        super().__init__(n_joints, period)
        if not 0.03 <= lookahead <= 0.2 or not 100 <= gain <= 2000:
            raise DriverError("ur_rtde: lookahead must be 0.03–0.2 s and gain 100–2000")
        self.host, self.lookahead, self.gain, self.watchdog_hz = host, lookahead, gain, watchdog_hz
        self._recv = None
        self._ctrl = None
        self._t0 = time.monotonic()
        self._q = [0.0] * n_joints
        self._watchdog_set = False
        self._idle_cycles = 0
        self._last_stamp = -1.0
        self._stale = 0
        self._link_lost = False  # the robot's socket closed: no call may go to ur-rtde's control
        self.stale_timeout = stale_timeout

    def _on_configure(self) -> None:
        import rtde_control
        import rtde_receive

        try:
            self._recv = rtde_receive.RTDEReceiveInterface(self.host)
            self._ctrl = rtde_control.RTDEControlInterface(self.host)
        except RuntimeError as exc:
            raise DriverError(f"ur_rtde: cannot connect to {self.host}: {exc}") from None
        if not self._ctrl.isProgramRunning():
            raise DriverError("ur_rtde: the control script is not running on the robot")
        self._watchdog_set = False
        self._idle_cycles = 0
        self._last_stamp = -1.0
        self._stale = 0
        self._link_lost = False

    def clear_faults(self) -> None:
        """On an operator re-arm: reconnect what was lost, restart the script if it stopped."""
        super().clear_faults()
        if self._recv is None or self._ctrl is None:
            return
        try:
            if not self._recv.isConnected():
                self._recv.reconnect()
            if not self._ctrl.isConnected():
                self._ctrl.reconnect()
            if not self._ctrl.isProgramRunning():
                self._ctrl.reuploadScript()
        except RuntimeError as exc:
            raise DriverError(f"ur_rtde: re-arm could not restore the connection: {exc}") from None
        # the data stream says PLAYING a few packets after the script runs again: wait for
        # it (bounded), or the next cycle's check faults again on the stale runtime state
        deadline = time.monotonic() + REARM_WAIT
        while self._recv.getRuntimeState() != PLAYING and time.monotonic() < deadline:
            time.sleep(0.01)
        self._watchdog_set = False  # set again at the next activation
        self._stale = 0
        self._link_lost = False

    def _on_activate(self) -> None:
        if self._recv.getSafetyMode() != SAFETY_NORMAL:
            raise LifecycleError("ur_rtde: the robot's safety mode is not NORMAL")
        if self.watchdog_hz > 0 and not self._watchdog_set:
            # armed from the first command on: if we go silent, the robot stops
            self._ctrl.setWatchdog(self.watchdog_hz)
            self._watchdog_set = True

    def _lost(self, exc: RuntimeError) -> None:
        # ur-rtde raises RuntimeError when its connection breaks mid-call
        self._link_lost = True
        self.report(
            DriverFault(FaultKind.CONNECTION_LOST, f"ur-rtde: {exc}", time.monotonic() - self._t0)
        )

    def _on_deactivate(self) -> None:
        if self._link_lost:
            # never call into the control interface then: on a dead socket ur-rtde's calls
            # try to reconnect and block (measured: for good); the RTDE watchdog set at
            # activation stops the robot
            return
        try:
            if self._ctrl is not None and self._ctrl.isConnected():
                self._ctrl.servoStop()
        except RuntimeError:
            pass  # already gone: the RTDE watchdog stops the robot

    def _on_shutdown(self) -> None:
        for iface in (self._ctrl, self._recv):
            if iface is not None:
                with contextlib.suppress(RuntimeError):
                    iface.disconnect()
        self._ctrl = self._recv = None

    def _check(self) -> None:
        r, t = self._recv, time.monotonic() - self._t0
        if not r.isConnected():
            self._link_lost = True
            self.report(DriverFault(FaultKind.CONNECTION_LOST, "RTDE receive connection lost", t))
            return
        stamp = r.getTimestamp()
        if stamp == self._last_stamp:
            self._stale += 1
            if self._stale * self.period > self.stale_timeout:
                self._link_lost = True  # data stopped: the socket may be dead too (see above)
                self.report(
                    DriverFault(FaultKind.TIMEOUT, f"no new RTDE data for {self._stale} cycles", t)
                )
        else:
            self._stale = 0
            self._last_stamp = stamp
        bits = r.getSafetyStatusBits()
        if bits & EMERGENCY_STOP_BIT:
            self.report(DriverFault(FaultKind.ROBOT_SAFETY, "emergency stop", t))
        elif bits & PROTECTIVE_STOP_BIT:
            self.report(DriverFault(FaultKind.ROBOT_SAFETY, "protective stop", t))
        elif r.getSafetyMode() != SAFETY_NORMAL:
            self.report(
                DriverFault(
                    FaultKind.ROBOT_SAFETY, f"safety mode {r.getSafetyMode()} is not NORMAL", t
                )
            )
        if r.getRuntimeState() != PLAYING:
            self.report(DriverFault(FaultKind.PROTOCOL, "the control script is not running", t))

    def read(self, state: JointState) -> None:
        if self._recv is None:
            raise LifecycleError("ur_rtde: read before configure")
        try:
            if not self.health.faulted:
                self._check()
            state.q[:] = self._recv.getActualQ()
            state.qd[:] = self._recv.getActualQd()
            state.t = self._recv.getTimestamp()  # the controller's clock: when q was measured
        except (RuntimeError, ValueError) as exc:  # ValueError: an empty vector after a loss
            self._lost(RuntimeError(str(exc)))

    def write(self, q_command: FloatArray) -> None:
        self._q[:] = q_command.tolist()
        # every servoJ updates input_int_register_0, which is what the RTDE watchdog watches
        try:
            self._ctrl.servoJ(self._q, 0.5, 0.5, self.period, self.lookahead, self.gain)
        except RuntimeError as exc:
            self._lost(exc)

    def advance(self) -> None:
        """Inactive: keep the watchdog fed so the script stays up while we hold."""
        if self._ctrl is None or not self._watchdog_set or self.health.faulted:
            return
        self._idle_cycles += 1
        # a kick waits for the script's "done" (~one RTDE period), so kick at ~4× the
        # watchdog's rate, not every cycle
        if self._idle_cycles >= max(1, round(1.0 / (4 * self.watchdog_hz * self.period))):
            self._idle_cycles = 0
            try:
                self._ctrl.kickWatchdog()
            except RuntimeError as exc:
                self._lost(exc)
