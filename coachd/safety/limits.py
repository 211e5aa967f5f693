"""Limits the safety gate enforces, and the events it reports."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import CoachdError, ParameterError
from coachd.validation import as_finite_array, check_positive

FloatArray = NDArray[np.float64]


class SafetyRule(StrEnum):
    NOT_FINITE = "not_finite"
    JOINT_WINDOW = "joint_window"
    VELOCITY = "velocity"
    WORKSPACE = "workspace"
    STALE_TARGET = "stale_target"
    DEADLINE = "deadline"
    DRIVER = "driver"
    MOTION_FILTER = "motion_filter"
    OPERATOR = "operator"  # e-stop


class SafetyAction(StrEnum):
    CLAMPED = "clamped"
    FAULT = "fault"


@dataclass(frozen=True)
class SafetyEvent:
    t: float
    rule: SafetyRule
    action: SafetyAction
    detail: str


class PreviewRejected(CoachdError):
    """A parameter set would leave the joint window or the workspace somewhere on its horizon."""

    def __init__(self, reason: str, events: list[SafetyEvent]):
        super().__init__(reason)
        self.events = events


@dataclass(frozen=True)
class SafetyLimits:
    q_min: FloatArray
    q_max: FloatArray
    v_max: FloatArray
    workspace_min: FloatArray  # (3,) box of the tool frame, world coordinates
    workspace_max: FloatArray
    velocity_margin: float = 1.2  # measured speed may exceed v_max by this factor
    window_margin: float = 0.02  # rad a measured joint may pass the window before a fault
    stale_timeout: float = 0.05  # s without a fresh target while executing

    def __post_init__(self) -> None:
        q_min = as_finite_array("q_min", self.q_min, (None,))
        n = q_min.size
        q_max = as_finite_array("q_max", self.q_max, (n,))
        v_max = as_finite_array("v_max", self.v_max, (n,))
        lo = as_finite_array("workspace_min", self.workspace_min, (3,))
        hi = as_finite_array("workspace_max", self.workspace_max, (3,))
        if np.any(q_min >= q_max):
            raise ParameterError("q_min must be below q_max for every joint")
        if np.any(v_max <= 0):
            raise ParameterError("v_max must be > 0 for every joint")
        if np.any(lo >= hi):
            raise ParameterError("workspace_min must be below workspace_max on every axis")
        check_positive("velocity_margin", self.velocity_margin)
        check_positive("stale_timeout", self.stale_timeout)
        for name, value in (
            ("q_min", q_min),
            ("q_max", q_max),
            ("v_max", v_max),
            ("workspace_min", lo),
            ("workspace_max", hi),
        ):
            object.__setattr__(self, name, value)

    @property
    def n_joints(self) -> int:
        return int(self.q_min.size)

    @classmethod
    def for_robot(
        cls,
        q_min: ArrayLike,
        q_max: ArrayLike,
        v_max: ArrayLike,
        workspace: tuple[ArrayLike, ArrayLike],
        **kw: float,
    ) -> SafetyLimits:
        return cls(
            np.asarray(q_min, float),
            np.asarray(q_max, float),
            np.asarray(v_max, float),
            np.asarray(workspace[0], float),
            np.asarray(workspace[1], float),
            **kw,
        )
