"""Profiles: the shipped YAML set-ups, their typed schema, loading and checks.

``load_profile("sim")`` or ``load_profile(Path("lab.yaml"), ["loop.rate=250"])``
returns a validated :class:`LoadedProfile`. This package is data: it imports
no process and no driver. Each process wires a profile into its own objects:
:mod:`coachd.daemon.setup` (the daemon's set-up), :mod:`coachd.learner.setup` (the
learner's task and settings); what every process builds alike (the bus settings, the
arm and its primitive, the message sizes) is in :mod:`coachd.wiring`.
"""

from coachd.config.errors import Problem, ProfileError
from coachd.config.loader import (
    DEFAULT_PROFILE,
    LoadedProfile,
    load_profile,
    shipped_profiles,
)

__all__ = [
    "DEFAULT_PROFILE",
    "LoadedProfile",
    "Problem",
    "ProfileError",
    "load_profile",
    "shipped_profiles",
]
