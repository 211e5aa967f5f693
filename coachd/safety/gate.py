"""The safety gate: the last check between the motion filter and the driver.

Per cycle, in order: NaN/Inf → fault; command outside the joint window →
clamp (Ruckig's community edition does not enforce position limits);
measured joints past the window by more than a margin → fault; measured
speed from Δq/dt above the limit × margin → fault; the tool frame (FK of the
command) outside the workspace box → fault; no fresh target for
``stale_timeout`` while executing → fault. A fault latches: the loop then
decelerates to standstill and only an operator re-arm clears it.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from coachd.robots.kinematics import Kinematics
from coachd.safety.limits import SafetyAction, SafetyEvent, SafetyLimits, SafetyRule

FloatArray = NDArray[np.float64]


class Verdict(IntEnum):
    PASS = 0
    CLAMPED = 1
    FAULT = 2


class SafetyGate:
    def __init__(self, limits: SafetyLimits, kinematics: Kinematics, dt: float):
        self.limits = limits
        self.kin = kinematics
        self.dt = dt
        self.events: list[SafetyEvent] = []  # appended only when something happens
        self.latched: SafetyEvent | None = None
        self._prev_q = np.zeros(limits.n_joints)
        self._have_prev = False
        self._speed = np.zeros(limits.n_joints)
        self._last_target_t = 0.0
        self._fid = kinematics.frame_id

    def reset(self, q: FloatArray, t: float) -> None:
        self._prev_q[:] = q
        self._have_prev = True
        self._last_target_t = t

    def rearm(self) -> None:
        self.latched = None

    def target_refreshed(self, t: float) -> None:
        self._last_target_t = t

    def _fault(self, t: float, rule: SafetyRule, detail: str) -> Verdict:
        event = SafetyEvent(t, rule, SafetyAction.FAULT, detail)
        self.events.append(event)
        if self.latched is None:
            self.latched = event
        return Verdict.FAULT

    def fault(self, t: float, rule: SafetyRule, detail: str) -> None:
        """Latch a fault found elsewhere (deadline, driver, operator e-stop)."""
        self._fault(t, rule, detail)

    def check(
        self, t: float, command: FloatArray, measured: FloatArray, *, executing: bool
    ) -> Verdict:
        """Check (and possibly clamp, in place) ``command``; returns the verdict."""
        lim = self.limits
        if not (np.isfinite(command).all() and np.isfinite(measured).all()):
            return self._fault(t, SafetyRule.NOT_FINITE, "NaN or Inf in command or measurement")
        verdict = Verdict.PASS
        if (command < lim.q_min).any() or (command > lim.q_max).any():
            j = int(np.argmax(np.maximum(lim.q_min - command, command - lim.q_max)))
            np.clip(command, lim.q_min, lim.q_max, out=command)
            self.events.append(
                SafetyEvent(
                    t,
                    SafetyRule.JOINT_WINDOW,
                    SafetyAction.CLAMPED,
                    f"joint {j} command clamped to its window",
                )
            )
            verdict = Verdict.CLAMPED
        m = lim.window_margin
        if (measured < lim.q_min - m).any() or (measured > lim.q_max + m).any():
            return self._fault(t, SafetyRule.JOINT_WINDOW, "measured joint outside its window")
        if self._have_prev:
            np.subtract(measured, self._prev_q, out=self._speed)
            np.abs(self._speed, out=self._speed)
            self._speed /= self.dt
            if (self._speed > lim.v_max * lim.velocity_margin).any():
                j = int(np.argmax(self._speed / lim.v_max))
                self._prev_q[:] = measured
                return self._fault(
                    t,
                    SafetyRule.VELOCITY,
                    f"joint {j} moved at {self._speed[j]:.3f} rad/s (limit {lim.v_max[j]:.3f})",
                )
        self._prev_q[:] = measured
        self._have_prev = True
        pin.framesForwardKinematics(self.kin.model, self.kin.data, command)
        p = self.kin.data.oMf[self._fid].translation
        if (p < lim.workspace_min).any() or (p > lim.workspace_max).any():
            return self._fault(
                t,
                SafetyRule.WORKSPACE,
                f"tool at {np.round(p, 3).tolist()} outside the workspace box",
            )
        if executing and t - self._last_target_t > lim.stale_timeout:
            return self._fault(
                t, SafetyRule.STALE_TARGET, f"no fresh target for {t - self._last_target_t:.3f} s"
            )
        return verdict
