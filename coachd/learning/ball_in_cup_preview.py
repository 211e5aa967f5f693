"""A ball-in-a-cup policy planned and previewed as the daemon of ``sim-ball-in-cup`` does.

The benchmark's roll-outs run in one process on the task's own kinematically
driven arm, whose motion filter clips a policy that asks for more than the
joint speed limits. On the daemon such a policy never moves: its planner
(:class:`coachd.daemon.planner.Planner`) solves the IK along the whole
horizon and previews it against the profile's joint window, joint speeds and
workspace box, and refuses it. :class:`DaemonPreview` is that planner, built
from the same profile with the same limits and kinematics as the daemon
(``daemon.setup.sim_setup``; the gate's limits as ``build_core`` sets them),
so that the benchmark refuses exactly what the daemon would and every number
it reports is one the robot could reproduce. What the learner does with a
refusal mirrors :mod:`coachd.learner.service` (see
:func:`coachd.learning.ball_in_cup.run_ball_in_cup`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from coachd.config.loader import resolve
from coachd.daemon.plan import Plan
from coachd.daemon.planner import Planner
from coachd.daemon.setup import sim_setup
from coachd.safety.gate import SafetyGate
from coachd.safety.limits import SafetyLimits

PROFILE = "sim-ball-in-cup"


class DaemonPreview:
    """Plans each policy and correction with the daemon's planner; says why it is refused."""

    def __init__(self, cup: str, profile: str = PROFILE):
        loaded = resolve(profile, (f"task.cup={cup}",))
        setup = sim_setup(loaded, pace=False)
        kin = setup.robot.kinematics()
        v = setup.limits.per_joint(kin.n_joints)[0]
        lim = setup.limits
        lower = kin.lower if lim.joint_lower is None else np.asarray(lim.joint_lower)
        upper = kin.upper if lim.joint_upper is None else np.asarray(lim.joint_upper)
        limits = SafetyLimits.for_robot(
            lower,
            upper,
            v,
            (lim.workspace_min, lim.workspace_max),
            velocity_margin=lim.velocity_margin,
        )
        self.limits = limits
        gate = SafetyGate(limits, setup.robot.kinematics(), setup.loop.period)
        seed = np.asarray(setup.initial_q, dtype=float)
        self.planner = Planner(setup.primitive, kin, setup.space, gate, seed)
        self.planner.active = self.planner.first_plan(setup.primitive.weights)
        self._current: Plan | None = None  # the accepted plan of the running roll-out
        self._version = 0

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
