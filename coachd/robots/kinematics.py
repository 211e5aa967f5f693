"""One kinematics interface over pinocchio: FK, frame Jacobian, damped-least-squares IK.

The task space is the position of one frame, restricted to ``task_axes``
(``(0, 1)`` for planar arms, ``(0, 1, 2)`` for spatial ones). Buffers are
allocated once; ``fk`` and ``jacobian`` return views into them, so copy a
result you want to keep across calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from coachd.errors import KinematicsError
from coachd.validation import as_finite_array

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class IKResult:
    q: FloatArray
    error: float  # task-space distance to the target at ``q``
    converged: bool
    iterations: int


class Kinematics:
    def __init__(self, model: pin.Model, frame: str, task_axes: tuple[int, ...] = (0, 1, 2)):
        if not model.existFrame(frame):
            raise KinematicsError(f"model {model.name!r} has no frame {frame!r}")
        if model.nq != model.nv:
            raise KinematicsError("only models with nq == nv (no free-flyer, no continuous) ")
        if not task_axes or any(a not in (0, 1, 2) for a in task_axes):
            raise KinematicsError(f"task_axes must be a subset of (0, 1, 2), got {task_axes}")
        self.model = model
        self.data = model.createData()
        self.frame = frame
        self.frame_id = model.getFrameId(frame)
        self.task_axes = tuple(task_axes)
        self._axes = np.asarray(task_axes)
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self._x = np.zeros(len(task_axes))
        self._jac = np.zeros((len(task_axes), model.nv))

    @property
    def n_joints(self) -> int:
        return int(self.model.nq)

    @property
    def n_task(self) -> int:
        return len(self.task_axes)

    def _q(self, q: ArrayLike) -> FloatArray:
        return as_finite_array("q", q, (self.n_joints,))

    def fk(self, q: ArrayLike) -> FloatArray:
        """Task-space position of the frame at joint positions ``q``."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        self._x[:] = self.data.oMf[self.frame_id].translation[self._axes]
        return self._x

    def pose(self, q: ArrayLike) -> FloatArray:
        """Homogeneous 4×4 pose of the frame in the world."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return np.array(self.data.oMf[self.frame_id].homogeneous)

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """Rows of the frame's linear Jacobian (world-aligned) for the task axes."""
        q = self._q(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        full = pin.getFrameJacobian(
            self.model, self.data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        self._jac[:] = full[self._axes, :]
        return self._jac

    def within_limits(self, q: ArrayLike) -> bool:
        q = self._q(q)
        return bool(np.all(q >= self.lower) and np.all(q <= self.upper))

    def clamp(self, q: ArrayLike) -> FloatArray:
        return np.clip(self._q(q), self.lower, self.upper)

    def ik(
        self,
        target: ArrayLike,
        q_seed: ArrayLike,
        *,
        tol: float = 1e-6,
        max_iter: int = 200,
        damping: float = 1e-2,
        max_step: float = 0.2,
    ) -> IKResult:
        """Damped-least-squares IK for the task position, seeded from ``q_seed``.

        Each step solves ``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e``, scaled so no joint moves
        more than ``max_step`` rad, then clamps to the joint limits. The seed
        matters: from the current joints the solution stays on the same branch,
        which is what a correction of the executed posture needs.
        """
        target = as_finite_array("target", target, (self.n_task,))
        q = self.clamp(q_seed)
        eye = np.eye(self.n_task) * damping**2
        model, data, fid, axes = self.model, self.data, self.frame_id, self._axes
        world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        err = np.inf
        for it in range(max_iter + 1):
            # one kinematics pass gives both the frame position and its Jacobian
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacement(model, data, fid)
            e = target - data.oMf[fid].translation[axes]
            err = float(np.sqrt(e @ e))
            if err < tol or it == max_iter:
                break
            jac = pin.getFrameJacobian(model, data, fid, world)[axes, :]
            dq = jac.T @ np.linalg.solve(jac @ jac.T + eye, e)
            biggest = float(np.max(np.abs(dq)))
            if biggest > max_step:
                dq *= max_step / biggest
            q = np.clip(q + dq, self.lower, self.upper)
        return IKResult(q, err, err < tol, it)
