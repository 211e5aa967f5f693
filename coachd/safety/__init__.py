"""Joint and workspace limits, the latching safety gate, and the policy preview."""

from coachd.safety.gate import SafetyGate, Verdict
from coachd.safety.limits import (
    PreviewRejected,
    SafetyAction,
    SafetyEvent,
    SafetyLimits,
    SafetyRule,
)
from coachd.safety.preview import preview_joint_path

__all__ = [
    "PreviewRejected",
    "SafetyAction",
    "SafetyEvent",
    "SafetyGate",
    "SafetyLimits",
    "SafetyRule",
    "Verdict",
    "preview_joint_path",
]
