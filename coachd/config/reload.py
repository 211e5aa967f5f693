"""SIGHUP: read the profile again and take the parts a running process may change.

The signal only raises a flag; the owner calls :meth:`ProfileReloader.take`
at a point where changing is safe (the learner between roll-outs, the
teacher between episodes). A profile that no longer validates changes
nothing and its problems are logged; changed keys the process cannot take
while running (its driver, loop, limits, primitive, …) are logged as
needing a restart and stay as they are.
"""

from __future__ import annotations

import logging
import signal
from dataclasses import dataclass
from types import FrameType
from typing import Any

from coachd.config.errors import ProfileError
from coachd.config.loader import LoadedProfile, load_profile

log = logging.getLogger("coachd.config")


@dataclass(frozen=True)
class Reload:
    profile: LoadedProfile  # the file as it is now
    applied: tuple[str, ...]  # changed keys this process takes now
    refused: tuple[str, ...]  # changed keys that need a restart


class ProfileReloader:
    def __init__(self, profile: LoadedProfile, applies: tuple[str, ...], who: str):
        self.running = _flatten(profile.resolved())
        self.profile = profile
        self.applies = applies  # key prefixes, e.g. ("learner.coach",)
        self.who = who
        self.requested = False
        self._old: Any = None

    def install(self) -> ProfileReloader:
        self._old = signal.signal(signal.SIGHUP, self._on_signal)
        return self

    def uninstall(self) -> None:
        if self._old is not None:
            signal.signal(signal.SIGHUP, self._old)
            self._old = None

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    def take(self) -> Reload | None:
        """The reload asked for since the last call, or None (nothing asked, or invalid)."""
        if not self.requested:
            return None
        self.requested = False
        p = self.profile
        try:
            fresh = load_profile(p.path, p.overrides)
        except ProfileError as exc:
            log.error("%s: SIGHUP: the profile does not load, nothing changed\n%s", self.who, exc)
            return None
        now = _flatten(fresh.resolved())
        changed = sorted(
            k for k in now.keys() | self.running.keys() if now.get(k) != self.running.get(k)
        )
        applied = tuple(k for k in changed if k.startswith(self.applies))
        refused = tuple(k for k in changed if not k.startswith(self.applies))
        for key in applied:
            self.running[key] = now.get(key)
        if refused:
            log.warning(
                "%s: SIGHUP: %s changed; applied only on a restart", self.who, ", ".join(refused)
            )
        if applied:
            log.info("%s: SIGHUP: applying %s", self.who, ", ".join(applied))
        elif not refused:
            log.info("%s: SIGHUP: the profile is unchanged", self.who)
        return Reload(fresh, applied, refused)


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{path}."))
        else:
            out[path] = value
    return out
