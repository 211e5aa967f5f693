"""Preview a parameter set over its whole horizon before it may move the robot.

:func:`preview_steps` does the work in slices (it yields between chunks of
forward kinematics) so that a planner can run it in a control loop's slack;
:func:`preview_joint_path` runs it in one go.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from coachd.robots.kinematics import Kinematics
from coachd.safety.limits import (
    PreviewRejected,
    SafetyAction,
    SafetyEvent,
    SafetyLimits,
    SafetyRule,
)

FloatArray = NDArray[np.float64]


def preview_joint_path(q: FloatArray, t: FloatArray, limits: SafetyLimits, kin: Kinematics) -> None:
    """Raise :class:`PreviewRejected` if the joint path ``q`` (n, n_joints) leaves a limit."""
    for _ in preview_steps(q, t, limits, kin):
        pass


def preview_steps(
    q: FloatArray, t: FloatArray, limits: SafetyLimits, kin: Kinematics, chunk: int = 8
) -> Iterator[None]:
    """:func:`preview_joint_path` as a generator: yields after every ``chunk`` FK evaluations."""
    if not np.isfinite(q).all():
        raise rejection(t, limits, not_finite=True)  # type: ignore[misc]
    window = first_joint_over((q < limits.q_min) | (q > limits.q_max), q)
    speed = None
    if q.shape[0] > 1:
        speeds = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
        speed = first_joint_over(speeds > limits.v_max, speeds)
    tool = np.empty((q.shape[0], 3))
    yield
    for i in range(q.shape[0]):  # pinocchio has no batch FK; compare all at once after
        pin.forwardKinematics(kin.model, kin.data, q[i])
        tool[i] = pin.updateFramePlacement(kin.model, kin.data, kin.frame_id).translation
        if i % chunk == chunk - 1:
            yield
    out = ((tool < limits.workspace_min) | (tool > limits.workspace_max)).any(axis=1)
    at = (int(np.argmax(out)), tool[int(np.argmax(out))]) if out.any() else None
    refused = rejection(t, limits, window=window, speed=speed, tool=at)
    if refused is not None:
        raise refused


def rejection(
    t: FloatArray,
    limits: SafetyLimits,
    *,
    not_finite: bool = False,
    window: tuple[int, int, float] | None = None,
    speed: tuple[int, int, float] | None = None,
    tool: tuple[int, ArrayLike] | None = None,
) -> PreviewRejected | None:
    """The refusal for what a preview found (None: nothing), with one event per rule.

    ``window``: (sample, joint, position) of the first joint outside its window;
    ``speed``: (sample, joint, speed) of the first one over its limit; ``tool``: (sample,
    position) of the first tool point outside the workspace. Shared by the Python preview
    and the compiled planner, so a learner reads the same refusal from either.
    """
    if not_finite:
        event = SafetyEvent(
            0.0, SafetyRule.NOT_FINITE, SafetyAction.FAULT, "preview contains NaN or Inf"
        )
        return PreviewRejected("policy preview is not finite", [event])
    events: list[SafetyEvent] = []
    if window is not None:
        i, j, value = window
        events.append(fault(t[i], SafetyRule.JOINT_WINDOW, f"joint {j} reaches {value:.3f} rad"))
    if speed is not None:
        i, j, value = speed
        needs = f"joint {j} needs {value:.3f} rad/s"
        events.append(fault(t[i], SafetyRule.VELOCITY, needs, f" (limit {limits.v_max[j]:.3f})"))
    if tool is not None:
        i, x = tool
        where = f"tool at {np.round(np.asarray(x, dtype=float), 3).tolist()}"
        events.append(fault(t[i], SafetyRule.WORKSPACE, where, " is outside the workspace box"))
    if not events:
        return None
    return PreviewRejected("; ".join(e.detail for e in events), events)


def first_joint_over(over: NDArray[np.bool_], values: FloatArray) -> tuple[int, int, float] | None:
    """(sample, joint, value) of the first sample's first joint where ``over`` holds."""
    if not over.any():
        return None
    i, j = np.argwhere(over)[0]
    return int(i), int(j), float(values[i, j])


def fault(at: float, rule: SafetyRule, what: str, after: str = "") -> SafetyEvent:
    """One refusal: "<what> at t = <at> s<after>", a fault of ``rule`` at ``at``."""
    return SafetyEvent(float(at), rule, SafetyAction.FAULT, f"{what} at t = {at:.3f} s{after}")
