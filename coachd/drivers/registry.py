"""Drivers chosen by name from the profile, like python-can's ``interface=``."""

from __future__ import annotations

import importlib
from typing import Any

from coachd.drivers.base import Driver
from coachd.errors import ParameterError

# name → "module:Class"; imported only when chosen, so a lab PC without a
# driver's dependencies can still run the others.
DRIVERS: dict[str, str] = {
    "mujoco": "coachd.drivers.mujoco_sim:MujocoDriver",
    "kuka_fri": "coachd.drivers.kuka_fri.driver:FriDriver",
    "ur_rtde": "coachd.drivers.ur_rtde:URDriver",
    "can_mit": "coachd.drivers.can_mit.driver:CanMitDriver",
}


def open_driver(name: str, **params: Any) -> Driver:
    try:
        target = DRIVERS[name]
    except KeyError:
        raise ParameterError(f"unknown driver {name!r}; available: {sorted(DRIVERS)}") from None
    module, cls = target.split(":")
    driver_cls = getattr(importlib.import_module(module), cls)
    return driver_cls(**params)
