"""coachd's compiled real-time core: the cycle kernel (one call per control cycle, see
coachd.daemon.numeric), the path planner (plans outside the cycle, see coachd.daemon.planner)
and the pacing sleep with the hypervisor's steal sampled beside it (coachd.daemon.timing)."""

from coachd_native._kernel import (
    MAX_EVENTS,
    PLAN_REPORT_SIZE,
    RUCKIG_VERSION,
    CycleKernel,
    PathPlanner,
    StealSampler,
    current_cpu,
    sleep_until,
)

__all__ = [
    "MAX_EVENTS",
    "PLAN_REPORT_SIZE",
    "RUCKIG_VERSION",
    "CycleKernel",
    "PathPlanner",
    "StealSampler",
    "current_cpu",
    "sleep_until",
]
