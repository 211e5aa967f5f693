"""What the learner learns on a daemon profile: task, primitive, COACH, teacher, units.

The learner rebuilds the primitive the daemon's profile executes (same
construction, same control period) and checks that they agree, so a
parameter set means the same motion on both sides.

Learning happens in the task's own units; the bus carries the robot's.
For via-point and advice-only tasks they coincide (the learner learns the
daemon's own primitive); a letter is learned in letter units (glyph size 1)
and drawn in metres, ``x_robot = offset + scale · x`` — exact for weights
too, because the ProMP basis is normalised; on a spatial arm the policy's
z row holds the drawing plane's height.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from coachd.bus.schema import Dims
from coachd.config.errors import Problem, ProfileError
from coachd.config.loader import LoadedProfile, resolve
from coachd.config.schema import AdviceOnly, Profile, ViaPoints
from coachd.config.task import ArmTaskSpec, task_parts
from coachd.errors import ParameterError
from coachd.learning.coach import CartesianUpdate, Coach, CoachConfig, JointSpaceUpdate
from coachd.learning.experiment import LearnerSettings, viapoint_coach
from coachd.learning.hybrid import HybridConfig
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.tasks.arm import ArmTask
from coachd.learning.tasks.ball_in_cup import ADAPT_FROM, GAIN_REFERENCE, BallInCupTask
from coachd.learning.tasks.ball_in_cup_teacher import BallInCupSpectator, SpectatorConfig
from coachd.learning.tasks.base import Task
from coachd.learning.tasks.terms import CostTerm, Effort, Smoothness
from coachd.learning.tasks.terms import ViaPoint as ViaPointTerm
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import (
    SimulatedTeacher,
    TeacherConfig,
    TrajectoryTeacher,
    ViaPointTeacher,
)
from coachd.robots.models import RobotModel
from coachd.wiring import message_dims, profile_arm

FloatArray = np.ndarray


@dataclass(frozen=True)
class LearningSetup:
    source: LoadedProfile  # the profile it was built from (reloaded on SIGHUP)
    profile: str
    task: Task
    primitive: LinearPrimitive  # in the task's units
    settings: LearnerSettings
    dims: Dims
    space: str
    make_coach: Callable[[], Coach]
    make_teacher: Callable[[TeacherConfig], SimulatedTeacher | BallInCupSpectator]
    default_method: str = "hybrid"
    # robot = offset + scale · task units (None: identity); robot dimensions beyond the
    # task's (a letter's z on a spatial arm) hold their offset
    offset: FloatArray | None = None
    scale: float = 1.0

    def coach(self) -> Coach:
        return self.make_coach()

    def to_robot_weights(self, w: FloatArray) -> FloatArray:
        if self.offset is None:
            return w
        out = np.repeat(self.offset[:, None], w.shape[-1], axis=1)
        out[: w.shape[0]] += self.scale * w
        return out

    def to_task(self, x: FloatArray) -> FloatArray:
        """Robot task-space positions (…, n_task) → the task's units."""
        if self.offset is None:
            return x
        k = self.primitive.n_dims
        return (x[..., :k] - self.offset[:k]) / self.scale


def arm_task(profile: Profile, robot: RobotModel, primitive: LinearPrimitive) -> ArmTask:
    """The profile's via-point or advice-only task on ``primitive`` (the daemon's)."""
    t = profile.task
    kin = robot.kinematics()
    terms: list[CostTerm] = []
    if isinstance(t, ViaPoints):
        for v in t.points:
            point = np.asarray(v.position, float)
            terms.append(ViaPointTerm(v.time, point, v.space, v.weight, kin))
        if t.smoothness > 0:
            terms.append(Smoothness(t.smoothness))
        if t.effort > 0:
            terms.append(Effort(t.effort, kin.model))
    elif not isinstance(t, AdviceOnly):
        raise ParameterError(f"task.kind {t.kind!r} is not a task on the profile's primitive")
    return ArmTask(primitive, kin, profile.primitive.space, tuple(terms))


def learner_settings(profile: Profile) -> LearnerSettings:
    lr, c = profile.learner, profile.learner.coach
    coach = c.model_dump(exclude={"delay_window"})
    if isinstance(c.error_magnitude, list):
        coach["error_magnitude"] = tuple(c.error_magnitude)
    return LearnerSettings(
        updater=lr.updater,
        exploration_std=lr.exploration_std,
        anneal_updates=lr.anneal_updates,
        exploration=lr.exploration,
        eliteness=lr.eliteness,
        hybrid=HybridConfig(lr.rollouts_per_update, lr.reuse),
        coach=CoachConfig(**coach),
        teacher=teacher_config(profile),
        delay_window=c.delay_window,
    )


def teacher_config(profile: Profile, seed: int | None = None) -> TeacherConfig:
    return TeacherConfig(**profile.teacher.model_dump(), seed=seed)


def learning_setup(
    profile: str | LoadedProfile, settings: LearnerSettings | None = None
) -> LearningSetup:
    """What the learner learns on ``profile`` (its learner and teacher sections)."""
    loaded = resolve(profile)
    prof = loaded.profile
    daemon = profile_arm(loaded)  # what the daemon executes
    dims = message_dims(daemon.robot, daemon.primitive)
    parts = task_parts(prof, daemon.robot)
    s = settings or learner_settings(prof)
    if parts is None:
        raise ProfileError(
            [
                Problem(
                    str(loaded.path),
                    "task.kind",
                    "none: nothing to learn on this profile (give it a task: via_points, "
                    "letter, advice_only; see docs/profiles.md)",
                )
            ]
        )
    task = parts.task
    if isinstance(task, BallInCupTask):
        setup = _ball_in_cup_setup(loaded, task, parts.policy, s, dims)
    elif isinstance(task, ArmTaskSpec):
        setup = _arm_setup(loaded, arm_task(prof, daemon.robot, daemon.primitive), s, dims)
    elif isinstance(task, ViaPointTask):
        setup = LearningSetup(
            loaded,
            loaded.name,
            task,
            parts.policy,
            s,
            dims,
            daemon.space,
            lambda: viapoint_coach(task, task.initial_primitive(), s.coach),
            ViaPointTeacher,
            default_method=prof.learner.method,
        )
    else:
        arm, policy = parts.arm, parts.policy
        if arm is None or policy is None:
            raise ParameterError(f"profile {loaded.name!r}: a letter needs its drawing arm")

        def coach() -> Coach:
            return Coach(
                2, policy.n_basis, 2, policy.dt, CartesianUpdate(policy.weight_scale), s.coach
            )

        setup = LearningSetup(
            loaded,
            loaded.name,
            task,
            policy,
            s,
            dims,
            daemon.space,
            coach,
            TrajectoryTeacher,
            default_method=prof.learner.method,
            offset=arm.centre.copy(),
            scale=arm.scale,
        )
    robot = setup.to_robot_weights(setup.primitive.weights)
    if (
        setup.primitive.n_basis != daemon.primitive.n_basis
        or robot.shape != daemon.primitive.weights.shape
        or not np.allclose(robot, daemon.primitive.weights, atol=1e-9)
    ):
        raise ParameterError(
            f"profile {loaded.name!r}: the task's primitive differs from the daemon's"
        )
    return setup


def _ball_in_cup_setup(
    loaded: LoadedProfile,
    task: BallInCupTask,
    policy: LinearPrimitive | None,
    settings: LearnerSettings,
    dims: Dims,
) -> LearningSetup:
    """The rim's ProMP in metres (the daemon's own); the person watching the ball teaches.

    The simulated person is the ball-in-a-cup spectator with its own sourced values
    (reaction time, depth and lateral acuity, engagement), not the profile's generic
    ``teacher`` section; with the small cup they use the rim as a visual cue.
    """
    if policy is None:
        raise ParameterError(f"profile {loaded.name!r}: ball-in-a-cup has no first policy")
    prim = policy
    # the hybrid judges corrections against PS's own gains: eq. 9-10's cost has no natural zero
    # and PI²-CMA adapts from the guided roll-outs too (ADAPT_FROM), as in the benchmark
    settings = replace(
        settings,
        adapt_from=ADAPT_FROM,
        hybrid=replace(settings.hybrid, gain_reference=GAIN_REFERENCE),
    )

    def coach() -> Coach:
        update = CartesianUpdate(prim.weight_scale)
        return Coach(3, prim.n_basis, 3, prim.dt, update, settings.coach)

    def teacher(config: TeacherConfig) -> BallInCupSpectator:
        seen = SpectatorConfig(seed=config.seed, use_rim_cue=task.cup == "small")
        return BallInCupSpectator(seen, task.toy.cup.inner_radius)

    return LearningSetup(
        loaded,
        loaded.name,
        task,
        prim,
        settings,
        dims,
        "cartesian",
        coach,
        teacher,
        default_method=loaded.profile.learner.method,
    )


def _arm_setup(
    loaded: LoadedProfile, task: ArmTask, settings: LearnerSettings, dims: Dims
) -> LearningSetup:
    """Via-points or advice alone on the daemon's own primitive, in the robot's units."""
    policy = task.primitive
    space = task.space

    def coach() -> Coach:
        scale = policy.weight_scale
        update = (
            JointSpaceUpdate(task.kinematics, scale) if space == "joint" else CartesianUpdate(scale)
        )
        n_task = task.kinematics.n_task
        return Coach(n_task, policy.n_basis, policy.n_dims, policy.dt, update, settings.coach)

    def teacher(config: TeacherConfig) -> SimulatedTeacher:
        task.require_reference()  # a simulated teacher needs something to aim at
        return ViaPointTeacher(config)

    return LearningSetup(
        loaded,
        loaded.name,
        task,
        policy,
        settings,
        dims,
        space,
        coach,
        teacher,
        default_method=loaded.profile.learner.method,
    )
