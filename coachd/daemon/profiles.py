"""Built-in simulation set-ups until the YAML profiles exist (operations issue).

* ``sim`` — the paper's 2-DoF via-point arm in MuJoCo, joint-space DMP, 500 Hz;
* ``sim-iiwa`` — the KUKA LBR iiwa 14, Cartesian DMP through per-cycle IK, 1 kHz;
* ``sim-ur5`` — the UR5, joint-space DMP, 500 Hz (e-Series RTDE rate);
* ``iiwa-fri`` — ``sim-iiwa`` on a real KUKA LBR (or ``coachd emulate fri``) over FRI,
  robot-clocked at the robot's 5 ms send period;
* ``ur5-rtde`` — ``sim-ur5`` on a UR controller (or ``coachd emulate ur``) over RTDE.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from coachd.bus.schema import Dims
from coachd.daemon.core import LoopConfig
from coachd.daemon.setup import MotionLimits, SimSetup, bus_dims
from coachd.drivers.mujoco_sim import MujocoParams
from coachd.errors import ParameterError
from coachd.learning.dmp import DMP
from coachd.learning.promp import ProMP
from coachd.learning.tasks.letters import (
    DrawingArm,
    LetterTask,
    demonstrated_policy,
    planar_drawing_arm,
    to_task_frame,
)
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.trajectory import Demonstration, min_jerk
from coachd.robots.models import iiwa14, planar_arm, planar_arm_3dof, ur5

IIWA_HOME = (0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0)
UR5_HOME = (0.0, -1.2, 1.5, -1.8, -1.57, 0.0)


def _reach(
    start: np.ndarray,
    offset: tuple[float, ...],
    duration: float,
    period: float,
    dims: tuple[str, ...],
) -> DMP:
    goal = start + np.asarray(offset)
    dmp = DMP(start, goal, duration=duration, dt=period, dims=dims)
    return dmp.fit(Demonstration(dmp.times, min_jerk(start, goal, dmp.times)), keep_endpoints=True)


def sim_profile(name: str, *, rate: float | None = None, pace: bool = True) -> SimSetup:
    if name == "sim":
        period = 1.0 / (rate or 500.0)
        task = ViaPointTask(n_dofs=2, dt=period)
        # the paper's abstract 2-link arm: its via-point optimum moves joint 1 at ~10 rad/s
        limits = MotionLimits(20.0, 400.0, 20_000.0, (-1.5, -1.5, -0.5), (1.5, 1.5, 0.5))
        return SimSetup(
            planar_arm(2), task.initial_primitive(), "joint", limits, LoopConfig(period, pace=pace)
        )
    if name == "sim-iiwa":
        period = 1.0 / (rate or 1000.0)
        robot = iiwa14()
        kin = robot.kinematics()
        x0 = kin.fk(np.array(IIWA_HOME)).copy()
        dmp = _reach(x0, (0.1, 0.15, -0.1), 1.0, period, ("x", "y", "z"))
        v = tuple(np.asarray(kin.model.velocityLimit).tolist())
        limits = MotionLimits(v, 10.0, 200.0, (-1.0, -1.0, 0.05), (1.0, 1.0, 1.4))
        return SimSetup(
            robot, dmp, "cartesian", limits, LoopConfig(period, pace=pace), initial_q=IIWA_HOME
        )
    if name == "sim-ur5":
        period = 1.0 / (rate or 500.0)
        q0 = np.array(UR5_HOME)
        dmp = _reach(
            q0, (0.4, -0.3, 0.3, 0.2, 0.3, 0.5), 1.5, period, tuple(f"q{i}" for i in range(6))
        )
        limits = MotionLimits(3.0, 15.0, 500.0, (-1.0, -1.0, -0.1), (1.0, 1.0, 1.2))
        return SimSetup(
            ur5(), dmp, "joint", limits, LoopConfig(period, pace=pace), initial_q=UR5_HOME
        )
    if name == "iiwa-fri":
        # the real robot's profile: only the driver differs from sim-iiwa (FRI at 5 ms)
        period = 1.0 / (rate or 200.0)
        base = sim_profile("sim-iiwa", rate=1.0 / period, pace=pace)
        return replace(
            base,
            driver="kuka_fri",
            driver_params={"bind": "0.0.0.0", "port": 30200, "version": "1.x"},
        )
    if name == "ur5-rtde":
        # sim-ur5 on a UR e-Series controller (or ``coachd emulate ur``) over RTDE at 500 Hz
        base = sim_profile("sim-ur5", rate=rate or 500.0, pace=pace)
        return replace(base, driver="ur_rtde", driver_params={"host": "127.0.0.1"})
    if name == "sim-letters" or name.startswith("sim-letters-"):
        # §6.1: the 3-DoF planar arm draws a letter (default "a"), Cartesian ProMP + IK, 100 Hz
        char = name.removeprefix("sim-letters").removeprefix("-") or "a"
        task, arm, policy = letter_setup(char)
        period = task.dt
        v, a, j = 3.0, 30.0, 1000.0
        box = (arm.centre[0] - 0.3, arm.centre[1] - 0.3, -0.1)
        top = (arm.centre[0] + 0.3, arm.centre[1] + 0.3, 0.1)
        return SimSetup(
            planar_arm_3dof(),
            to_task_frame(policy, arm),
            "cartesian",
            MotionLimits(v, a, j, box, top),
            LoopConfig(period, pace=pace),
            mujoco=MujocoParams(substeps=20),
            initial_q=tuple(arm.seed.tolist()),
        )
    raise ParameterError(
        f"unknown profile {name!r}; built in: sim, sim-iiwa, sim-ur5, iiwa-fri, ur5-rtde, "
        "sim-letters[-CHAR]"
    )


def letter_setup(char: str) -> tuple[LetterTask, DrawingArm, ProMP]:
    """The letter task, the drawing arm and the demonstrated policy (letter units, seeded)."""
    task = LetterTask(char)
    try:
        task.reference_path  # noqa: B018 — raises for a glyph the font lacks
    except Exception as exc:
        raise ParameterError(f"no letter {char!r} in the Hershey cursive font ({exc})") from exc
    return task, planar_drawing_arm(), demonstrated_policy(task, seed=ord(char))


def with_loop(setup: SimSetup, **changes: object) -> SimSetup:
    return replace(setup, loop=replace(setup.loop, **changes))


def profile_dims(name: str) -> Dims:
    """Bus message sizes of a profile (for clients that only need those)."""
    return bus_dims(sim_profile(name))
