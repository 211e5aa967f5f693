"""Small builders for daemon tests: real MuJoCo, real Ruckig, real pinocchio."""

from __future__ import annotations

import numpy as np

from coachd.daemon.core import LoopConfig
from coachd.daemon.setup import MotionLimits, SimSetup, build_core
from coachd.learning.dmp import DMP
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.trajectory import Demonstration, min_jerk
from coachd.robots import iiwa14, planar_arm

PERIOD = 0.002
PLANAR_LIMITS = MotionLimits(10.0, 200.0, 10_000.0, (-1.5, -1.5, -0.5), (1.5, 1.5, 0.5))
IIWA_Q0 = (0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0)


def planar_setup(**loop) -> SimSetup:
    task = ViaPointTask(n_dofs=2, dt=PERIOD)
    cfg = LoopConfig(PERIOD, pace=False, **loop)
    return SimSetup(planar_arm(2), task.initial_primitive(), "joint", PLANAR_LIMITS, cfg)


def iiwa_cartesian_setup(**loop) -> SimSetup:
    robot = iiwa14()
    kin = robot.kinematics()
    x0 = kin.fk(np.array(IIWA_Q0)).copy()
    goal = x0 + np.array([0.1, 0.15, -0.1])
    dmp = DMP(x0, goal, duration=1.0, dt=PERIOD, dims=("x", "y", "z"))
    dmp.fit(
        Demonstration(dmp.times, min_jerk(x0, goal, dmp.times)),
        keep_endpoints=True,
    )
    limits = MotionLimits(1.5, 10.0, 200.0, (-1.0, -1.0, 0.05), (1.0, 1.0, 1.4))
    return SimSetup(
        robot, dmp, "cartesian", limits, LoopConfig(PERIOD, pace=False, **loop), initial_q=IIWA_Q0
    )


def core_with_records(setup: SimSetup, **kw):
    records: list[dict] = []
    core = build_core(
        setup,
        on_rollout=lambda r: records.append(
            {**r.trimmed(), "completed": r.completed, "index": r.index, "events": list(r.events)}
        ),
        **kw,
    )
    return core, records
