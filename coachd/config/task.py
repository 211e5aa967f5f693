"""The task a profile describes: its definition, first policy, drawing arm and home pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coachd.config.schema import AdviceOnly, BallInCup, Letter, Profile, ViaPoint, ViaPoints
from coachd.errors import ParameterError
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.tasks.ball_in_cup import BallInCupTask
from coachd.learning.tasks.ball_in_cup_demo import demonstration_policy
from coachd.learning.tasks.letters import (
    DrawingArm,
    LetterTask,
    demonstrated_policy,
    planar_drawing_arm,
)
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.robots.models import RobotModel


@dataclass(frozen=True)
class TaskParts:
    """What a task contributes: its definition, first policy (task units), drawing arm.

    ``policy`` is None for a task on the profile's own primitive (via-points,
    advice only): the learner then learns the primitive the daemon runs.
    """

    task: ViaPointTask | LetterTask | ArmTaskSpec | BallInCupTask
    policy: LinearPrimitive | None
    arm: DrawingArm | None = None  # letters: the task → robot frame (offset, scale)


@dataclass(frozen=True)
class ArmTaskSpec:
    """A via-point or advice-only task before its primitive is built (needs home first)."""

    kind: str


def drawing_arm(profile: Profile, robot: RobotModel, letter: Letter) -> DrawingArm:
    """The profile's arm drawing on its plane: a planar arm's own, a spatial arm's z = centre."""
    if robot.name == "planar_3dof" and letter.centre is None and letter.size == 0.3:
        return planar_drawing_arm()
    kin = robot.kinematics()
    if letter.centre is None:
        raise ParameterError(f"a letter on {robot.name} needs task.centre (where to draw it)")
    spatial = kin.n_task == 3
    centre = np.asarray(letter.centre if spatial else letter.centre[:2], float)
    home = profile.robot.home
    fits = home is not None and len(home) == kin.n_joints  # else the home check names it
    start = np.asarray(home, float) if fits else np.zeros(kin.n_joints)
    seed = kin.ik(centre, start, max_iter=300, tol=1e-7).q
    plane = float(centre[2]) if spatial else None
    return DrawingArm(robot.name, kin, centre, letter.size, seed, plane_z=plane)


def task_parts(profile: Profile, robot: RobotModel) -> TaskParts | None:
    t, p = profile.task, profile.primitive
    period = p.dt  # the primitive's own sampling, not the control period
    if isinstance(t, ViaPoint):
        task = ViaPointTask(
            n_dofs=robot.n_joints,
            dt=period,
            duration=p.duration,
            n_basis=p.n_basis,
            via_time=t.via_time,
            via_weight=t.via_weight,
            policy_space=p.space,
        )
        return TaskParts(task, task.initial_primitive())
    if isinstance(t, Letter):
        letter = LetterTask(t.letter, duration=p.duration, dt=period, n_basis=p.n_basis)
        try:
            letter.reference_path  # noqa: B018 — raises for a glyph the font lacks
        except Exception as exc:
            raise ParameterError(f"no letter {t.letter!r} in the Hershey cursive font") from exc
        policy = demonstrated_policy(letter, seed=ord(t.letter))
        return TaskParts(letter, policy, drawing_arm(profile, robot, t))
    if isinstance(t, ViaPoints | AdviceOnly):
        return TaskParts(ArmTaskSpec(t.kind), None)
    if isinstance(t, BallInCup):
        return ball_in_cup_parts(profile, t)
    return None


def ball_in_cup_task(profile: Profile, t: BallInCup) -> BallInCupTask:
    p = profile.primitive
    return BallInCupTask(
        cup=t.cup,
        duration=p.duration,
        dt=p.dt,
        n_basis=p.n_basis,
        alpha=t.alpha,
        settle=profile.loop.settle_time,
    )


def ball_in_cup_parts(profile: Profile, t: BallInCup) -> TaskParts:
    """The task and its first policy: the demonstration fitted, or the cup held still."""
    task = ball_in_cup_task(profile, t)
    if t.start == "demo":
        return TaskParts(task, demonstration_policy(task, t.demo_seed))
    return TaskParts(task, task.initial_primitive())


def home_pose(profile: Profile, robot: RobotModel, parts: TaskParts | None) -> np.ndarray:
    if profile.robot.home is not None:
        return np.array(profile.robot.home, float)
    if parts is not None and parts.arm is not None:
        return parts.arm.seed.copy()
    if parts is not None and isinstance(parts.task, ViaPointTask | BallInCupTask):
        return (
            parts.task.start.copy()
            if isinstance(parts.task, ViaPointTask)
            else (parts.task.start_joints.copy())
        )
    return np.zeros(robot.n_joints)
