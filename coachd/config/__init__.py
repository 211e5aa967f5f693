"""Profiles: the shipped YAML set-ups, their typed schema, loading and building.

``load_profile("sim")`` or ``load_profile(Path("lab.yaml"), ["loop.rate=250"])``
returns a validated :class:`LoadedProfile`; :mod:`coachd.config.build` turns
it into the daemon's set-up, the learner's settings and the bus settings.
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
