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
from coachd.daemon.profiles import letter_setup, sim_profile
from coachd.daemon.setup import bus_dims
from coachd.errors import ParameterError
from coachd.learning.coach import CartesianUpdate, Coach, CoachConfig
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


def learning_setup(profile: str, settings: LearnerSettings | None = None) -> LearningSetup:
    daemon = sim_profile(profile)
    dims = bus_dims(daemon)
    if profile == "sim":
        task = ViaPointTask(n_dofs=daemon.robot.kinematics().n_joints, dt=daemon.loop.period)
        s = settings or LearnerSettings()
        setup = LearningSetup(
            profile,
            task,
            task.initial_primitive(),
            s,
            dims,
            daemon.space,
            lambda: viapoint_coach(task, task.initial_primitive(), s.coach),
            ViaPointTeacher,
        )
    elif profile.startswith("sim-letters"):
        char = profile.removeprefix("sim-letters").removeprefix("-") or "a"
        letter, arm, policy = letter_setup(char)
        # the letters' COACH constants and a participant like bench/letters.py's first
        s = settings or LearnerSettings(
            coach=CoachConfig(error_magnitude=0.05),
            teacher=TeacherConfig(
                feedback_probability=0.8,
                delay_min=0.15,
                delay_max=0.25,
                dead_band=0.01,
                wrong_sign_probability=0.02,
            ),
        )

        def coach() -> Coach:
            return Coach(
                2, policy.n_basis, 2, policy.dt, CartesianUpdate(policy.weight_scale), s.coach
            )

        setup = LearningSetup(
            profile,
            letter,
            policy,
            s,
            dims,
            daemon.space,
            coach,
            TrajectoryTeacher,
            default_method="coach",
            offset=arm.centre[:2].copy(),
            scale=arm.scale,
        )
    else:
        raise ParameterError(
            f"profile {profile!r} has no learning task; with one: sim, sim-letters[-CHAR]"
        )
    robot = setup.to_robot_weights(setup.primitive.weights)
    if setup.primitive.layout != daemon.primitive.layout or not np.allclose(
        robot, daemon.primitive.weights, atol=1e-9
    ):
        raise ParameterError(f"profile {profile!r}: the task's primitive differs from the daemon's")
    return setup
