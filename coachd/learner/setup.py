"""What the learner learns on a daemon profile: the task, its primitive and the constants.

The learner rebuilds the same primitive the daemon's profile executes
(same construction, same control period), so a parameter set means the
same motion on both sides; the bus decoders check the shapes.
"""

from __future__ import annotations

from dataclasses import dataclass

from coachd.bus.schema import Dims
from coachd.daemon.profiles import sim_profile
from coachd.daemon.setup import bus_dims
from coachd.errors import ParameterError
from coachd.learning.coach import Coach
from coachd.learning.experiment import LearnerSettings, viapoint_coach
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import TeacherConfig

TASKS = {"sim": "viapoint"}


@dataclass(frozen=True)
class LearningSetup:
    profile: str
    task: ViaPointTask
    primitive: LinearPrimitive
    settings: LearnerSettings
    dims: Dims
    space: str

    def coach(self) -> Coach:
        return viapoint_coach(self.task, self.primitive, self.settings.coach)


def learning_setup(profile: str, settings: LearnerSettings | None = None) -> LearningSetup:
    if profile not in TASKS:
        raise ParameterError(
            f"profile {profile!r} has no learning task; profiles with one: {sorted(TASKS)}"
        )
    daemon = sim_profile(profile)
    task = ViaPointTask(n_dofs=daemon.robot.kinematics().n_joints, dt=daemon.loop.period)
    primitive = task.initial_primitive()
    if primitive.layout != daemon.primitive.layout or primitive.n_samples != (
        daemon.primitive.n_samples
    ):
        raise ParameterError(f"profile {profile!r}: the task's primitive differs from the daemon's")
    return LearningSetup(
        profile, task, primitive, settings or LearnerSettings(), bus_dims(daemon), daemon.space
    )


def default_teacher(seed: int | None) -> TeacherConfig:
    return TeacherConfig(seed=seed)
