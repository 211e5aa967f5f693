"""What every process of a profile builds alike: its bus settings, its arm and primitive, and
the sizes of its bus messages.

The daemon, the learner, the recorder, the advice clients, the tracker, the router and the
demo launcher all open the same bus, with the same settings, and check every message
against the same sizes. Where this lives follows from three rules:

* ``config/`` is data (schema, loading, checks) and has no arrow up into a process. Turning
  a profile into objects is wiring, so it does not belong there.
* ``bus/`` cannot hold it either. It reads a :class:`~coachd.config.schema.Profile`, and
  ``config/schema.py`` imports ``bus.session``, so ``bus/`` importing ``config/`` would be a
  cycle between the two packages.
* It is not the daemon's own. In ``daemon/setup.py`` it made every client import the
  daemon's set-up (the MuJoCo driver, Ruckig, the planner; 1.9 s) to learn a port.

So it sits here, beside the processes that use it. It imports ``bus/`` and ``config/``, and
neither of them imports it, so no import cycle runs through it (``tests/test_config_layers.py``
checks both). Importing it loads only the bus: the profile's loader, and the robot model and
primitive (pinocchio, and MuJoCo for a ball-in-a-cup task), are imported when the arm or the
sizes are asked for. A client that only opens the bus therefore starts without them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from coachd.bus.schema import Dims
from coachd.bus.security import BusSecurity
from coachd.bus.session import BusConfig

if TYPE_CHECKING:
    from coachd.config.loader import LoadedProfile
    from coachd.config.schema import Profile
    from coachd.learning.primitive import LinearPrimitive
    from coachd.robots.models import RobotModel


def bus_config(profile: Profile, endpoint: str | None = None) -> BusConfig:
    """The profile's bus settings; ``endpoint`` (``--bus``) overrides its endpoint.

    Every process of the profile opens this bus (the daemon, or a router, hosts it).
    """
    b = profile.bus
    return BusConfig(
        robot=b.robot,
        endpoint=endpoint or b.endpoint,
        mode=b.mode,
        connect=tuple(b.connect),
        listen=b.listen,
        listen_any=b.listen_any,
        lease_ms=b.lease_ms,
        security=BusSecurity(
            credentials=b.security.credentials,
            usrpwd=b.security.usrpwd,
            tls=b.security.tls,
            acl=b.security.acl,
            robots=tuple(b.security.robots),
            insecure=b.security.insecure,
        ),
    )


@dataclass(frozen=True)
class ProfileArm:
    """The robot a profile drives and the primitive it starts from (in the robot's units)."""

    robot: RobotModel
    primitive: LinearPrimitive
    space: Literal["joint", "cartesian"]
    home: np.ndarray  # the joints the primitive starts from


def profile_arm(loaded: LoadedProfile) -> ProfileArm:
    """The profile's robot and initial primitive, as the daemon executes them."""
    from coachd.config.primitive import initial_primitive
    from coachd.config.robot import robot_model
    from coachd.config.task import home_pose, task_parts

    profile = loaded.profile
    robot = robot_model(profile, loaded.path)
    parts = task_parts(profile, robot)
    home = home_pose(profile, robot, parts)
    primitive = initial_primitive(profile, robot, home, parts, loaded.path)
    return ProfileArm(robot, primitive, profile.primitive.space, home)


def message_dims(robot: RobotModel, primitive: LinearPrimitive) -> Dims:
    """The sizes every bus decoder of this arm and primitive checks shapes against."""
    kin = robot.kinematics()
    p = primitive
    return Dims(kin.n_joints, kin.n_task, p.n_dims, p.n_basis, max_samples=4 * p.n_samples + 10_000)


def profile_dims(profile: str | LoadedProfile) -> Dims:
    """The bus message sizes of a profile (for the processes that need only those)."""
    from coachd.config.loader import resolve

    arm = profile_arm(resolve(profile))
    return message_dims(arm.robot, arm.primitive)
