"""The learner keeps its skill file up to date: after every roll-out, and when it stops.

The skill holds the primitive the daemon executes (robot units), with the
learner's current policy — the PI² mean, or COACH's carried weights — so
``coachd skill replay`` runs what was learned. A learner started from a
skill (``primitive.initial: skill``) continues its learning curve and says
where it came from.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from coachd.config.files import skill_file
from coachd.learner.service import LearnerService
from coachd.learner.setup import LearningSetup
from coachd.learning.skill_file import (
    PrimitiveSpec,
    Skill,
    check_name,
    load_skill,
    now,
    profile_digest,
    provenance,
    save_skill,
)
from coachd.wiring import profile_arm


class SkillSaver:
    def __init__(self, setup: LearningSetup, path: Path, method: str, seed: int):
        self.setup = setup
        self.path = Path(path)
        self.method = method
        loaded = setup.source
        daemon = profile_arm(loaded)  # what the daemon executes
        self.primitive = daemon.primitive
        self.space = daemon.space
        self.robot = daemon.robot.name
        self.settings = loaded.resolved()
        self.digest = profile_digest(self.settings)
        self.earlier: list[dict[str, Any]] = []
        self.created = now()
        origin: dict[str, Any] = {"profile_files": [str(f) for f in loaded.files], "seed": seed}
        prof = loaded.profile
        if prof.primitive.initial == "skill":
            source = skill_file(prof, loaded.path)
            start = load_skill(source)
            self.earlier = list(start.curve)
            self.created = start.created
            origin["refined_from"] = {
                "file": str(source),
                "sha256": hashlib.sha256(source.read_bytes()).hexdigest(),
                "profile": start.profile_name,
                "rollouts": start.rollouts,
            }
        self.provenance = provenance(**origin)
        self.name = check_name(self.path.name.removesuffix(".skill.json").removesuffix(".json"))
        self.saved_at = -1

    def weights(self, service: LearnerService) -> np.ndarray:
        """The learned policy in the robot's units."""
        w = service.carry if self.method == "coach" else service.learner.mean_weights
        return self.setup.to_robot_weights(np.asarray(w, float))

    def skill(self, service: LearnerService) -> Skill:
        base = len(self.earlier)
        curve = self.earlier + [{**e, "rollout": base + i} for i, e in enumerate(service.history)]
        return Skill(
            name=self.name,
            robot=self.robot,
            primitive=PrimitiveSpec.of(self.primitive, self.space, self.weights(service)),
            task=self.settings["task"],
            profile_name=self.setup.profile,
            profile_sha256=self.digest,
            profile=self.settings,
            method=self.method,
            curve=curve,
            provenance=self.provenance,
            created=self.created,
            updated=now(),
        )

    def update(self, service: LearnerService, *, force: bool = False) -> None:
        """Write the skill when a roll-out was added since the last write (or ``force``)."""
        if force or service.rollouts != self.saved_at:
            save_skill(self.path, self.skill(service))
            self.saved_at = service.rollouts
