"""The daemon's set-up: a profile made into plain settings, and a core assembled from them.

The bus settings, the arm and the message sizes, which every process builds alike, are in
:mod:`coachd.wiring`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from coachd.bus.schema import Dims
from coachd.config.loader import LoadedProfile, resolve
from coachd.config.schema import Mujoco, Profile
from coachd.daemon.core import DaemonCore, LoopConfig
from coachd.daemon.executor import Executor
from coachd.daemon.motion_filter import MotionFilter
from coachd.daemon.record import RolloutRecord
from coachd.drivers.base import Driver
from coachd.drivers.mujoco_sim import MujocoDriver, MujocoParams
from coachd.drivers.registry import open_driver
from coachd.learning.primitive import LinearPrimitive
from coachd.robots.models import RobotModel
from coachd.safety.gate import SafetyGate
from coachd.safety.limits import SafetyLimits
from coachd.wiring import message_dims, profile_arm


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint limits for Ruckig and the gate (scalars broadcast to every joint)."""

    velocity: float | tuple[float, ...]
    acceleration: float | tuple[float, ...]
    jerk: float | tuple[float, ...]
    workspace_min: tuple[float, float, float] = (-2.0, -2.0, -2.0)
    workspace_max: tuple[float, float, float] = (2.0, 2.0, 2.0)
    joint_lower: tuple[float, ...] | None = None  # narrower than the description's; None: its
    joint_upper: tuple[float, ...] | None = None
    velocity_margin: float = 1.2  # measured speed may exceed the planned limit by this factor

    def per_joint(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(
            np.broadcast_to(np.asarray(v, float), (n,)).copy()  # type: ignore[return-value]
            for v in (self.velocity, self.acceleration, self.jerk)
        )


@dataclass(frozen=True)
class SimSetup:
    robot: RobotModel
    primitive: LinearPrimitive
    space: Literal["joint", "cartesian"]
    limits: MotionLimits
    loop: LoopConfig
    mujoco: MujocoParams = field(default_factory=MujocoParams)
    initial_q: tuple[float, ...] | None = None
    driver: str = "mujoco"
    driver_params: dict[str, Any] = field(default_factory=dict)


def build_core(
    setup: SimSetup,
    driver: Driver | None = None,
    on_rollout: Callable[[RolloutRecord], None] | None = None,
    ik_seed: ArrayLike | None = None,
) -> DaemonCore:
    kin = setup.robot.kinematics()
    n = kin.n_joints
    v, a, j = setup.limits.per_joint(n)
    if driver is None and setup.driver == "mujoco":
        # a robot with a scene of its own (ball-in-a-cup: the toy) brings its simulation
        simulation = getattr(setup.robot, "simulation", None)
        if simulation is not None:
            driver = simulation(setup.loop.period, setup.mujoco, setup.initial_q)
        else:
            driver = MujocoDriver(setup.robot, setup.loop.period, setup.mujoco, setup.initial_q)
    elif driver is None:
        driver = open_driver(
            setup.driver, n_joints=n, period=setup.loop.period, **setup.driver_params
        )
    seed = ik_seed if ik_seed is not None else setup.initial_q
    gate = safety_gate(setup)
    # the planner previews with its own kinematics (it runs between cycles, the gate in them)
    executor = Executor(
        setup.primitive, kin, setup.space, period=setup.loop.period, gate=gate, ik_seed=seed
    )
    motion = MotionFilter(setup.loop.period, v, a, j)
    brake = getattr(driver, "limit_motion", None)
    if brake is not None:  # a driver that brakes on its own after a fault: within these limits
        brake(v, a, j)
    follow = getattr(driver, "follow_motion", None)
    if follow is not None:  # a torque-level drive: feed-forward from the planned motion
        follow(motion.velocity, motion.acceleration, kin.model)
    return DaemonCore(driver, executor, motion, gate, setup.loop, on_rollout)


def safety_gate(setup: SimSetup) -> SafetyGate:
    """The gate of this set-up's daemon: the profile's joint window (the model's where it
    gives none), joint speeds with their margin, and workspace box."""
    kin = setup.robot.kinematics()
    lim = setup.limits
    lower = kin.lower if lim.joint_lower is None else np.asarray(lim.joint_lower)
    upper = kin.upper if lim.joint_upper is None else np.asarray(lim.joint_upper)
    limits = SafetyLimits.for_robot(
        lower,
        upper,
        lim.per_joint(kin.n_joints)[0],
        (lim.workspace_min, lim.workspace_max),
        velocity_margin=lim.velocity_margin,
    )
    return SafetyGate(limits, kin, setup.loop.period)


def bus_dims(setup: SimSetup) -> Dims:
    """The sizes every bus decoder of this set-up checks shapes against."""
    return message_dims(setup.robot, setup.primitive)


def with_loop(setup: SimSetup, **changes: object) -> SimSetup:
    return replace(setup, loop=replace(setup.loop, **changes))


# ---- a profile's set-up


def loop_config(profile: Profile, pace: bool = True) -> LoopConfig:
    lp = profile.loop
    return LoopConfig(1.0 / lp.rate, pace=pace, **lp.model_dump(exclude={"rate"}))


def motion_limits(profile: Profile) -> MotionLimits:
    lim = profile.limits

    def values(v: float | list[float]) -> float | tuple[float, ...]:
        return tuple(v) if isinstance(v, list) else v

    pos = lim.position
    return MotionLimits(
        values(lim.velocity),
        values(lim.acceleration),
        values(lim.jerk),
        tuple(lim.workspace.min),  # type: ignore[arg-type]
        tuple(lim.workspace.max),  # type: ignore[arg-type]
        joint_lower=tuple(pos.lower) if pos else None,
        joint_upper=tuple(pos.upper) if pos else None,
        velocity_margin=lim.velocity_margin,
    )


def driver_choice(profile: Profile) -> tuple[str, dict[str, Any], MujocoParams]:
    d = profile.driver
    if isinstance(d, Mujoco):
        params = d.model_dump(exclude={"type"})
        return "mujoco", {}, MujocoParams(**params)
    params = d.model_dump(exclude={"type", "controller"})
    return d.type, params, MujocoParams()


def sim_setup(loaded: LoadedProfile, *, pace: bool = True) -> SimSetup:
    """The daemon's set-up of a profile."""
    profile = loaded.profile
    arm = profile_arm(loaded)
    driver, params, mujoco = driver_choice(profile)
    return SimSetup(
        arm.robot,
        arm.primitive,
        arm.space,
        motion_limits(profile),
        loop_config(profile, pace),
        mujoco=mujoco,
        initial_q=tuple(arm.home.tolist()),
        driver=driver,
        driver_params=params,
    )


def daemon_setup(
    profile: str | LoadedProfile, *, rate: float | None = None, pace: bool = True
) -> SimSetup:
    """The daemon's set-up of a profile, optionally at another (validated) loop rate."""
    loaded = resolve(profile, (f"loop.rate={rate!r}",) if rate else ())
    return sim_setup(loaded, pace=pace)
