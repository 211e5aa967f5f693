"""Policies planned and previewed as a profile's daemon would, with no robot and no loop.

An in-process benchmark runs its roll-outs on a task's own kinematically driven arm,
whose motion filter clips a policy that asks for more than the joint speed limits. On
the daemon such a policy never moves: its planner (:class:`coachd.daemon.planner.Planner`)
solves the IK along the whole horizon and previews it against the profile's joint window,
joint speeds and workspace box, and refuses it. :class:`DaemonPreview` is that planner,
built from the same profile by the same set-up (:func:`coachd.daemon.setup.sim_setup`,
the gate of :func:`coachd.daemon.setup.safety_gate`), so that a benchmark refuses exactly
what the daemon would and every number it reports is one the robot could reproduce.

It lives with the daemon because it is the daemon's planning; the learning library only
sees it through the two methods its runs call (``plan`` and ``correct``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from coachd.config.loader import resolve
from coachd.daemon.plan import Plan
from coachd.daemon.planner import Planner
from coachd.daemon.setup import safety_gate, sim_setup


class DaemonPreview:
    """Plans each policy and correction with the daemon's planner; says why it is refused."""

    def __init__(self, profile: str, overrides: tuple[str, ...] = ()):
        setup = sim_setup(resolve(profile, overrides), pace=False)
        seed = np.asarray(setup.initial_q, dtype=float)
        kin = setup.robot.kinematics()
        self.planner = Planner(setup.primitive, kin, setup.space, safety_gate(setup), seed)
        self.planner.active = self.planner.first_plan(setup.primitive.weights)
        self._current: Plan | None = None  # the accepted plan of the running roll-out
        self._version = 0

    @classmethod
    def ball_in_cup(cls, cup: str) -> DaemonPreview:
        """The ``sim-ball-in-cup`` daemon's, with the given cup."""
        return cls("sim-ball-in-cup", (f"task.cup={cup}",))

    def plan(self, weights: ArrayLike) -> str | None:
        """A roll-out's policy: None if the daemon accepts it, else its refusal."""
        return self._job(weights, None, -1)

    def correct(self, weights: ArrayLike, keep: int) -> str | None:
        """A correction of the running roll-out, keeping samples up to ``keep``."""
        if self._current is None:
            raise RuntimeError("a correction needs an accepted plan")
        return self._job(weights, self._current, keep)

    def _job(self, weights: ArrayLike, base: Plan | None, keep: int) -> str | None:
        self._version += 1
        planner = self.planner
        planner.submit(np.asarray(weights, dtype=float), self._version, base, keep)
        planner.work(None)
        outcome = planner.outcomes[-1]
        assert outcome.version == self._version
        if not outcome.accepted:
            return outcome.reason
        # the executor swaps the ready plan in: it is the one playing, and the next
        # roll-out's IK starts from its first sample as on the daemon
        self._current = planner.ready
        planner.active, planner.ready = planner.ready, None
        return None
