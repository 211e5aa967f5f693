"""What the learner learns on a daemon profile: task, primitive, COACH, teacher, units.

The learner rebuilds the primitive the daemon's profile executes (same
construction, same control period) and checks that they agree, so a
parameter set means the same motion on both sides.

Learning happens in the task's own units; the bus carries the robot's.
For the via-point task they coincide; a letter is learned in letter units
(glyph size 1) and drawn in metres, ``x_robot = offset + scale · x`` —
exact for weights too, because the ProMP basis is normalised.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from coachd.bus.schema import Dims
from coachd.config.build import learner_settings, resolve, sim_setup, task_parts
from coachd.config.errors import Problem, ProfileError
from coachd.config.loader import LoadedProfile
from coachd.daemon.setup import bus_dims
from coachd.errors import ParameterError
from coachd.learning.coach import CartesianUpdate, Coach
from coachd.learning.experiment import LearnerSettings, viapoint_coach
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.tasks.base import Task
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import (
    SimulatedTeacher,
    TeacherConfig,
    TrajectoryTeacher,
    ViaPointTeacher,
)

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
    make_teacher: Callable[[TeacherConfig], SimulatedTeacher]
    default_method: str = "hybrid"
    offset: FloatArray | None = None  # robot = offset + scale · task units (None: identity)
    scale: float = 1.0

    def coach(self) -> Coach:
        return self.make_coach()

    def to_robot_weights(self, w: FloatArray) -> FloatArray:
        return w if self.offset is None else self.offset[:, None] + self.scale * w

    def to_task(self, x: FloatArray) -> FloatArray:
        """Robot task-space positions (…, n_task) → the task's units."""
        return x if self.offset is None else (x - self.offset) / self.scale


def learning_setup(
    profile: str | LoadedProfile, settings: LearnerSettings | None = None
) -> LearningSetup:
    """What the learner learns on ``profile`` (its learner and teacher sections)."""
    loaded = resolve(profile)
    prof = loaded.profile
    daemon = sim_setup(loaded, pace=False)
    dims = bus_dims(daemon)
    n_joints = daemon.robot.kinematics().n_joints
    parts = task_parts(prof, n_joints)
    s = settings or learner_settings(prof)
    if parts is None:
        raise ProfileError(
            [
                Problem(
                    str(loaded.path),
                    "task.kind",
                    "none: nothing to learn on this profile (with a task: sim, sim-letters, "
                    "can-arm)",
                )
            ]
        )
    task = parts.task
    if isinstance(task, ViaPointTask):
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
        arm = parts.arm
        policy = parts.policy
        assert arm is not None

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
            offset=arm.centre[:2].copy(),
            scale=arm.scale,
        )
    robot = setup.to_robot_weights(setup.primitive.weights)
    if setup.primitive.layout != daemon.primitive.layout or not np.allclose(
        robot, daemon.primitive.weights, atol=1e-9
    ):
        raise ParameterError(
            f"profile {loaded.name!r}: the task's primitive differs from the daemon's"
        )
    return setup
