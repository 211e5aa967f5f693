"""Every Zenoh key expression coachd uses, in one place: ``coachd/<robot>/…``."""

from __future__ import annotations

from dataclasses import dataclass

ROLES = ("daemon", "learner", "client", "tracker", "recorder")


@dataclass(frozen=True)
class Keys:
    robot: str = "sim"

    def __post_init__(self) -> None:
        if not self.robot or any(c in self.robot for c in "/*$?#"):
            raise ValueError(f"robot name {self.robot!r} may not contain / * $ ? #")

    def _k(self, tail: str) -> str:
        return f"coachd/{self.robot}/{tail}"

    @property
    def state(self) -> str:
        return self._k("state")

    @property
    def advice(self) -> str:
        return self._k("advice")

    @property
    def command(self) -> str:
        return self._k("command")

    @property
    def stop(self) -> str:
        """stop and e-stop travel on their own key, so no flood on ``command`` can drop them."""
        return self._k("stop")

    @property
    def policy(self) -> str:
        return self._k("policy")

    @property
    def policy_ack(self) -> str:
        return self._k("policy/ack")

    @property
    def rollout(self) -> str:
        return self._k("rollout")

    @property
    def event(self) -> str:
        return self._k("event")

    @property
    def progress(self) -> str:
        return self._k("learner/progress")

    @property
    def observation(self) -> str:
        return self._k("observation")

    @property
    def advice_result(self) -> str:
        return self._k("learner/advice_result")

    @property
    def plan(self) -> str:
        return self._k("learner/plan")

    @property
    def everything(self) -> str:
        return self._k("**")

    def alive(self, role: str, ident: str) -> str:
        if role not in ROLES:
            raise ValueError(f"role {role!r} is not one of {ROLES}")
        return self._k(f"alive/{role}/{ident}")

    def alive_all(self, role: str) -> str:
        return self._k(f"alive/{role}/*")
