"""Robot descriptions and kinematics (pinocchio).

* :func:`planar_arm` — N-DoF planar arm with equal links (built here, URDF text);
* :func:`planar_arm_3dof` — the 3-DoF planar arm of the letter-writing set-up;
* :func:`ur5` — the UR5 from the ``example-robot-data`` package (loaded by path);
* :func:`iiwa14` — the KUKA LBR iiwa 14 R820, described by us (``descriptions/``).
"""

from coachd.robots.kinematics import IKResult, Kinematics
from coachd.robots.models import (
    RobotModel,
    iiwa14,
    planar_arm,
    planar_arm_3dof,
    robot_by_name,
    ur5,
)

__all__ = [
    "IKResult",
    "Kinematics",
    "RobotModel",
    "iiwa14",
    "planar_arm",
    "planar_arm_3dof",
    "robot_by_name",
    "ur5",
]
