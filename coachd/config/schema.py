"""The typed schema of a profile: what each key is, its type, range and default.

Every section is a strict pydantic model that forbids unknown keys, so a typo
is an error and not a silently ignored setting. Defaults come from the
dataclasses the values end up in, so a number is written down once. Checks
that need more than one key, or the robot description, live in
:mod:`coachd.config.consistency`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from annotated_types import Len
from pydantic import BaseModel, ConfigDict, Field

from coachd.bus.session import BusConfig
from coachd.daemon.core import LoopConfig
from coachd.drivers.mujoco_sim import MujocoParams
from coachd.learning.coach import CoachConfig
from coachd.learning.experiment import LearnerSettings
from coachd.learning.hybrid import HybridConfig
from coachd.learning.teachers import TeacherConfig

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Len(3, 3)]
PerJoint = Positive | Annotated[list[Positive], Len(1)]  # a scalar applies to every joint
Port = Annotated[int, Field(ge=1, le=65535)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Robot(Section):
    description: str = Field(
        description="a shipped model (planar_2dof, planar_3dof, iiwa14, ur5) or a URDF path, "
        "relative to the profile file"
    )
    frame: str | None = Field(None, description="task frame (default: the shipped model's)")
    task_axes: list[Annotated[int, Field(ge=0, le=2)]] | None = Field(
        None, description="which of x, y, z the task space uses (default: the shipped model's)"
    )
    home: list[Finite] | None = Field(
        None, description="rad: where the simulation starts and reach primitives begin"
    )


class Mujoco(Section):
    type: Literal["mujoco"]
    kp: Positive = MujocoParams.kp
    kv: Positive = MujocoParams.kv
    armature: NonNegative = MujocoParams.armature
    damping: NonNegative = MujocoParams.damping
    substeps: Annotated[int, Field(ge=1, le=100)] = MujocoParams.substeps
    gravity: bool = MujocoParams.gravity


class KukaFri(Section):
    type: Literal["kuka_fri"]
    bind: str = "0.0.0.0"
    port: Port = 30200
    version: Literal["1.x", "2.x"] = "1.x"
    timeout_periods: Annotated[float, Field(ge=1, le=100)] = 5.0
    connect_timeout: Positive = 10.0


class UrRtde(Section):
    type: Literal["ur_rtde"]
    host: str = "127.0.0.1"
    lookahead: Annotated[float, Field(ge=0.03, le=0.2)] = 0.1
    gain: Annotated[float, Field(ge=100, le=2000)] = 300.0
    watchdog_hz: Positive = 10.0
    stale_timeout: Positive = 0.05
    controller: Literal["e-series", "cb3"] = Field(
        "e-series", description="sets the highest RTDE rate: 500 Hz e-Series, 125 Hz CB3"
    )


class CanMotor(Section):
    id: Annotated[int, Field(ge=1, le=0x7FF)]
    position: Positive = Field(12.5, description="±rad the drive's 16-bit position spans")
    velocity: Positive = Field(50.0, description="±rad/s of the 12-bit velocity")
    torque: Positive = Field(12.0, description="±N·m of the 12-bit torque")
    kp_max: Positive = 500.0
    kd_max: Positive = 5.0
    direction: Literal[1, -1] = 1
    offset: Finite = Field(0.0, description="rad: joint angle when the motor reads 0")


class CanMit(Section):
    type: Literal["can_mit"]
    interface: str = Field("socketcan", description="python-can interface (virtual in tests)")
    channel: str = "can0"
    bitrate: Annotated[int, Field(ge=10_000, le=1_000_000)] = 1_000_000
    firmware: Literal["cubemars", "damiao"] = Field(
        "cubemars", description="the reply layout (Damiao: error code and temperatures)"
    )
    kp: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        300.0, description="N·m/rad while commanding"
    )
    kd: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(3.0, description="N·m·s/rad")
    damping: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        1.0, description="N·m·s/rad while not commanding (Kp = 0): the arm brakes, holds nothing"
    )
    reply_timeout: Positive = Field(0.002, description="s: a motor silent this long faults")
    max_temperature: Positive = Field(80.0, description="°C")
    connect_timeout: Positive = Field(1.0, description="s for every motor to answer at start")
    motors: Annotated[list[CanMotor], Len(1)]


Driver = Annotated[Mujoco | KukaFri | UrRtde | CanMit, Field(discriminator="type")]

_LOOP = LoopConfig(period=1.0)


class Loop(Section):
    rate: Annotated[float, Field(gt=0, le=10_000)] = Field(description="control rate, Hz")
    spin: Annotated[float, Field(ge=0, le=0.005)] = _LOOP.spin
    max_consecutive_misses: Annotated[int, Field(ge=1, le=1000)] = _LOOP.max_consecutive_misses
    settle_time: Annotated[float, Field(ge=0, le=10)] = _LOOP.settle_time
    start_tolerance: Annotated[float, Field(gt=0, le=0.5)] = _LOOP.start_tolerance
    late_threshold: Annotated[float, Field(gt=0, le=0.01)] = _LOOP.late_threshold
    realtime_priority: Annotated[int, Field(ge=1, le=99)] | None = None
    lock_memory: bool = False


class Box(Section):
    min: Vec3
    max: Vec3


class JointRange(Section):
    lower: list[Finite]
    upper: list[Finite]


class Limits(Section):
    velocity: PerJoint = Field(description="rad/s, scalar or per joint; ≤ the description's")
    acceleration: PerJoint = Field(description="rad/s²")
    jerk: PerJoint = Field(description="rad/s³")
    position: JointRange | None = Field(
        None, description="rad: narrower than the description's joint limits"
    )
    workspace: Box = Field(description="m: the tool frame stays inside this box")


class Primitive(Section):
    type: Literal["dmp", "promp"]
    space: Literal["joint", "cartesian"]
    n_basis: Annotated[int, Field(ge=2, le=500)]
    duration: Annotated[float, Field(gt=0, le=120)] = Field(description="s")
    initial: Literal["task", "reach"] = Field(
        description="task: the task's first policy; reach: min-jerk from home by goal_offset"
    )
    goal_offset: list[Finite] | None = Field(
        None, description="reach: goal − start (rad in joint space, m in Cartesian)"
    )


class NoTask(Section):
    kind: Literal["none"]


class ViaPoint(Section):
    kind: Literal["viapoint"]
    via_time: Positive = 0.3
    via_weight: Positive = 1e8


class Letter(Section):
    kind: Literal["letter"]
    letter: Annotated[str, Len(1, 1)] = "a"


Task = Annotated[NoTask | ViaPoint | Letter, Field(discriminator="kind")]

_COACH = CoachConfig()
_TEACHER = TeacherConfig()
_LEARNER = LearnerSettings()
_HYBRID = HybridConfig()


class Coach(Section):
    error_magnitude: Positive | Annotated[list[Positive], Len(1)] = Field(
        description="e per task dimension, task units"
    )
    beta: Probability = _COACH.beta
    bias: Probability = _COACH.bias
    delay_min: NonNegative = _COACH.delay_min
    delay_max: Positive = _COACH.delay_max
    max_alpha: Annotated[float, Field(ge=1e-6, le=10)] = _COACH.max_alpha


class Learner(Section):
    method: Literal["hybrid", "ps", "coach"] = "hybrid"
    updater: Literal["pi2", "pibb"] = _LEARNER.updater
    exploration_std: Positive = _LEARNER.exploration_std
    anneal_updates: Annotated[int, Field(ge=1)] = _LEARNER.anneal_updates
    eliteness: Positive = _LEARNER.eliteness
    rollouts_per_update: Annotated[int, Field(ge=2, le=1000)] = _HYBRID.rollouts_per_update
    reuse: Annotated[int, Field(ge=0)] = _HYBRID.reuse
    coach: Coach


class Teacher(Section):
    feedback_probability: Probability = _TEACHER.feedback_probability
    probability_decay: NonNegative = _TEACHER.probability_decay
    delay_min: NonNegative = _TEACHER.delay_min
    delay_max: NonNegative = _TEACHER.delay_max
    dead_band: NonNegative = _TEACHER.dead_band
    wrong_sign_probability: Probability = _TEACHER.wrong_sign_probability
    judge_interval: Positive = _TEACHER.judge_interval


_BUS = BusConfig()


class Bus(Section):
    robot: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")] = Field(
        description="the key prefix: coachd/<robot>/…"
    )
    endpoint: str = Field(
        _BUS.endpoint, description="the daemon's listener; empty: $COACHD_BUS or the default"
    )
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = Field(default_factory=list, description="a router, a remote daemon")
    listen_any: bool = _BUS.listen_any
    lease_ms: Annotated[int, Field(ge=100, le=60_000)] = _BUS.lease_ms


class Telemetry(Section):
    state_rate: Annotated[float, Field(gt=0, le=1000)] = Field(
        100.0, description="Hz of the daemon's state messages (a divisor of the loop rate)"
    )
    save: str | None = Field(None, description="coachd record: .rrd file (default: none)")
    viewer: bool = False
    connect: str | None = Field(None, description="coachd record: a running viewer's URL")


class Profile(Section):
    description: str = ""
    robot: Robot
    driver: Driver
    loop: Loop
    limits: Limits
    primitive: Primitive
    task: Task
    learner: Learner
    teacher: Teacher = Teacher()
    bus: Bus
    telemetry: Telemetry = Telemetry()
