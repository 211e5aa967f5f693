"""The preview's refusals: one event per rule, each naming the first sample that breaks it."""

from __future__ import annotations

import numpy as np
import pytest

from coachd.robots.models import planar_arm
from coachd.safety.limits import PreviewRejected, SafetyAction, SafetyLimits, SafetyRule
from coachd.safety.preview import preview_joint_path


def test_a_path_that_breaks_every_rule_is_refused_with_each_rule_at_its_first_sample():
    kin = planar_arm(2).kinematics()
    box = ([1.5, -2.0, -2.0], [2.0, 2.0, 2.0])  # the 1 m arm never reaches x = 1.5
    limits = SafetyLimits.for_robot([-1.0, -1.0], [1.0, 1.0], [1.0, 4.0], box)
    t = np.array([0.0, 0.1, 0.2, 0.3])
    q = np.array([[0.0, 0.0], [0.0, 0.3], [0.5, 0.3], [0.5, 1.25]])  # joint 0: 5 rad/s
    with pytest.raises(PreviewRejected) as err:
        preview_joint_path(q, t, limits, kin)
    events = err.value.events
    assert [e.rule for e in events] == [
        SafetyRule.JOINT_WINDOW,
        SafetyRule.VELOCITY,
        SafetyRule.WORKSPACE,
    ]
    assert all(e.action is SafetyAction.FAULT for e in events)
    assert [e.t for e in events] == [0.3, 0.1, 0.0]
    tool = np.round(kin.pose(q[0])[:3, 3], 3).tolist()  # the first of all outside
    assert [e.detail for e in events] == [
        "joint 1 reaches 1.250 rad at t = 0.300 s",
        "joint 0 needs 5.000 rad/s at t = 0.100 s (limit 1.000)",
        f"tool at {tool} at t = 0.000 s is outside the workspace box",
    ]
    assert str(err.value) == "; ".join(e.detail for e in events)


def test_a_path_within_every_limit_passes_and_one_that_is_not_finite_is_refused():
    kin = planar_arm(2).kinematics()
    limits = SafetyLimits.for_robot([-1.0, -1.0], [1.0, 1.0], [1.0, 1.0], ([-2.0] * 3, [2.0] * 3))
    t = np.array([0.0, 0.1])
    preview_joint_path(np.array([[0.0, 0.0], [0.05, -0.05]]), t, limits, kin)
    with pytest.raises(PreviewRejected) as err:
        preview_joint_path(np.array([[0.0, np.nan], [0.0, 0.0]]), t, limits, kin)
    assert [e.rule for e in err.value.events] == [SafetyRule.NOT_FINITE]
