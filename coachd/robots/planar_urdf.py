"""URDF text for planar serial arms, so pinocchio and MuJoCo load one description."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_LINK_RADIUS = 0.01  # visual cylinder radius, metres
_DENSITY = 2700.0  # aluminium, kg/m³: gives plausible masses for the sim driver


def _rod_inertial(length: float) -> str:
    mass = _DENSITY * np.pi * _LINK_RADIUS**2 * length
    i_perp = mass * length**2 / 12.0
    i_axis = 0.5 * mass * _LINK_RADIUS**2
    return (
        f'<inertial><origin xyz="{length / 2:.9g} 0 0"/><mass value="{mass:.9g}"/>'
        f'<inertia ixx="{i_axis:.9g}" iyy="{i_perp:.9g}" izz="{i_perp:.9g}" '
        f'ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def _rod_geometry(length: float) -> str:
    # URDF cylinders lie along z; turn them onto the link's x axis. Visual only:
    # the arms are abstract benchmark arms, and with 50 links of 2 cm their
    # rods would overlap non-adjacent neighbours and jam a physics engine.
    geom = (
        f'<origin xyz="{length / 2:.9g} 0 0" rpy="0 1.5707963267948966 0"/>'
        f'<geometry><cylinder radius="{_LINK_RADIUS}" length="{length:.9g}"/></geometry>'
    )
    return f"<visual>{geom}</visual>"


def planar_arm_urdf(
    link_lengths: Sequence[float],
    *,
    name: str = "planar_arm",
    joint_limit: float = np.pi,
    velocity_limit: float = 20.0,  # the abstract arms: the via-point optimum needs ~10 rad/s
    effort_limit: float = 50.0,
) -> str:
    """A chain of revolute joints about z, each link along its own x axis.

    Joint ``j{i}`` sits at the base of link ``link{i}``; the fixed frame ``tip``
    is at the end of the last link. With all angles 0 the arm lies along +x.
    """
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">', '<link name="base"/>']
    parent = "base"
    offset = 0.0
    for i, length in enumerate(link_lengths):
        link = f"link{i}"
        parts.append(f'<link name="{link}">{_rod_inertial(length)}{_rod_geometry(length)}</link>')
        parts.append(
            f'<joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="{link}"/>'
            f'<origin xyz="{offset:.9g} 0 0"/><axis xyz="0 0 1"/>'
            f'<limit lower="{-joint_limit:.9g}" upper="{joint_limit:.9g}" '
            f'velocity="{velocity_limit:.9g}" effort="{effort_limit:.9g}"/></joint>'
        )
        parent, offset = link, float(length)
    parts.append('<link name="tip"/>')
    parts.append(
        f'<joint name="tip_joint" type="fixed"><parent link="{parent}"/><child link="tip"/>'
        f'<origin xyz="{offset:.9g} 0 0"/></joint>'
    )
    parts.append("</robot>\n")
    return "\n".join(parts)
