"""Executor: phase → primitive target → joint target, one sample per control cycle.

Joint-space primitives give the joint target directly; Cartesian ones go
through a few damped-least-squares IK iterations per cycle, seeded with the
previous cycle's solution (the arm moves little in one period, so 1–3
iterations converge). A new parameter set is swapped in at the start of a
cycle (never half-way through one); a DMP's state is continuous across the
swap, and the motion filter bounds the jerk of whatever reaches the robot.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.primitive import LinearPrimitive
from coachd.robots.kinematics import Kinematics
from coachd.validation import as_finite_array

FloatArray = NDArray[np.float64]
Space = Literal["joint", "cartesian"]


class Executor:
    def __init__(
        self,
        primitive: LinearPrimitive,
        kinematics: Kinematics,
        space: Space = "joint",
        *,
        ik_iterations: int = 3,
        ik_seed: ArrayLike | None = None,
    ):
        if space not in ("joint", "cartesian"):
            raise ParameterError(f"space must be 'joint' or 'cartesian', got {space!r}")
        n_out = kinematics.n_joints if space == "joint" else kinematics.n_task
        if primitive.n_dims != n_out:
            raise ParameterError(
                f"a {space} primitive for this robot needs {n_out} dims, has {primitive.n_dims}"
            )
        self.primitive = primitive
        self.kin = kinematics
        self.space: Space = space
        self.ik_iterations = ik_iterations
        self._stepper = primitive.stepper()
        self._weights = primitive.weights
        self._pending = np.zeros_like(self._weights)
        self._pending_version = -1
        self.has_pending = False
        self.version = 0
        self.q_target = np.zeros(kinematics.n_joints)
        self.qd_target = np.zeros(kinematics.n_joints)  # feed-forward for the motion filter
        self.qdd_target = np.zeros(kinematics.n_joints)
        self._qd_prev = np.zeros(kinematics.n_joints)
        self._dt = primitive.dt
        self.x_task = np.zeros(kinematics.n_task)
        self._seed = (
            np.zeros(kinematics.n_joints)
            if ik_seed is None
            else as_finite_array("ik_seed", ik_seed, (kinematics.n_joints,)).copy()
        )
        self.ik_error = 0.0
        self._sample = 0
        # start poses are computed when a parameter set arrives, never inside a cycle
        self._start_q = self.joint_path()[0]
        self._pending_start_q = self._start_q.copy()

    @property
    def weights(self) -> FloatArray:
        return self._weights

    @property
    def index(self) -> int:
        return self._stepper.index

    @property
    def done(self) -> bool:
        return self._stepper.index >= self.primitive.n_samples

    @property
    def phase(self) -> float:
        """Phase of the sample the last ``step`` produced, 0 … 1."""
        return min(self._sample / (self.primitive.n_samples - 1), 1.0)

    def load(self, weights: ArrayLike, version: int, start_q: ArrayLike | None = None) -> None:
        """Queue a parameter set; it takes effect at the start of the next cycle.

        ``start_q`` is its first joint pose (the preview has it); computed here if not given.
        """
        w = as_finite_array("weights", weights, self.primitive.layout.shape)
        start = self.joint_path(w)[0] if start_q is None else start_q
        self._pending[:] = w
        self._pending_start_q[:] = start
        self._pending_version = int(version)
        self.has_pending = True

    def _swap(self) -> None:
        self._weights, self._pending = self._pending, self._weights
        self._start_q, self._pending_start_q = self._pending_start_q, self._start_q
        self.version = self._pending_version
        self.has_pending = False

    def start(self) -> None:
        if self.has_pending:
            self._swap()
        self._stepper.reset()

    def joint_path(self, weights: ArrayLike | None = None) -> FloatArray:
        """The joint path a parameter set would execute (for the preview)."""
        out = self.primitive.rollout(self._weights if weights is None else weights).x
        if self.space == "joint":
            return out
        # the first pose converges fully; then one DLS step per sample from the previous one
        # (samples are a period apart: the residual stays ~1e-6 m; the gate checks each cycle)
        q = np.empty((out.shape[0], self.kin.n_joints))
        seed = self.kin.ik(out[0], self._seed, max_iter=100, tol=1e-6).q.copy()
        q[0] = seed
        for i in range(1, out.shape[0]):
            self.kin.ik_step_into(out[i], seed, 1)
            q[i] = seed
        return q

    def start_pose(self) -> FloatArray:
        """Joint pose of the first sample of the parameter set the next roll-out runs."""
        q0 = self._pending_start_q if self.has_pending else self._start_q
        self._seed[:] = q0
        return q0

    def step(self) -> FloatArray:
        """Target for this cycle; advances the primitive by one sample."""
        if self.has_pending:
            self._swap()
        self._sample = self._stepper.index
        first = self._sample == 0
        y = self._stepper.step(self._weights)
        if self.space == "joint":
            self.q_target[:] = y
            self.qd_target[:] = self._stepper.velocity
            self.qdd_target[:] = self._stepper.acceleration
            self.x_task[:] = self.kin.fk(y)
        else:
            self.ik_error = self.kin.ik_step_into(y, self._seed, self.ik_iterations)
            self._qd_prev[:] = self.qd_target
            if first:
                self.qd_target[:] = 0.0
            else:  # joint velocity and acceleration of the IK solution, by differences
                np.subtract(self._seed, self.q_target, out=self.qd_target)
                self.qd_target /= self._dt
            np.subtract(self.qd_target, self._qd_prev, out=self.qdd_target)
            self.qdd_target /= self._dt
            self.q_target[:] = self._seed
            self.x_task[:] = y
        if self.done:  # the last sample: come to rest on it
            self.qd_target[:] = 0.0
            self.qdd_target[:] = 0.0
        return self.q_target
