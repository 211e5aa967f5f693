"""Discrete Dynamic Movement Primitive (paper eq. 2–3).

Variant, stated exactly (users of DMP libraries keep asking which one they have):

* transformation system (Ijspeert et al. 2013 form, no (g − y₀) scaling by
  default, as in the paper's eq. 3):
  τ v̇ = α_y (β_y (g − x) − v) + γ(t) · g(z)ᵀ w,  τ ẋ = v, with β_y = α_y / 4
  (critically damped) and τ = the movement's duration;
* canonical system τ ż = −α_z z, z(0) = 1; the normalised Gaussian basis g(z)
  has its centres at z(t_b) for t_b equally spaced over the movement;
* gating γ: ``"sigmoid"`` (default, after Kulvicius et al. 2012) keeps the
  forcing term at full strength until ~80 % of the duration and fades it to
  zero at the end, so every basis function can shape the movement and the
  goal is still reached. ``"phase"`` is the classic γ = z, whose forcing is
  already small by mid-movement (z(0.6 τ) ≈ 0.06 with α_z = ln 100) — a poor
  match for a via-point at 60 % of the movement and for local corrections;
* ``goal_scaling=True`` multiplies the forcing by (g − x₀) (Ijspeert 2002);
* integration: semi-implicit Euler at the sampling period dt, the same in
  the vectorised roll-out and the step-wise executor.

The system is linear in the forcing term, so the vectorised roll-out is a
pre-computed impulse response applied as one matrix product to a whole batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.basis import GaussianBasis
from coachd.learning.primitive import LinearPrimitive, PrimitiveStepper
from coachd.learning.trajectory import Demonstration, Trajectory, as_demonstrations
from coachd.validation import as_finite_array, check_positive

FloatArray = NDArray[np.float64]
Gating = Literal["sigmoid", "phase"]

ALPHA_Z = float(np.log(100.0))  # phase reaches 0.01 at t = τ


class DMP(LinearPrimitive):
    def __init__(
        self,
        start: ArrayLike,
        goal: ArrayLike,
        *,
        duration: float,
        dt: float,
        n_basis: int = 10,
        dims: Sequence[str] | None = None,
        alpha_y: float = 25.0,
        alpha_z: float = ALPHA_Z,
        gating: Gating = "sigmoid",
        goal_scaling: bool = False,
        overlap: float = 0.6,
    ):
        start = as_finite_array("start", start)
        start = np.atleast_1d(start)
        goal = np.atleast_1d(as_finite_array("goal", goal, start.shape))
        if start.ndim != 1:
            raise ParameterError(f"start must be a vector, got shape {start.shape}")
        names = tuple(dims) if dims is not None else tuple(f"q{i}" for i in range(start.size))
        if len(names) != start.size:
            raise ParameterError(f"dims has {len(names)} names for {start.size} dimensions")
        super().__init__(names, n_basis, duration, dt)
        if gating not in ("sigmoid", "phase"):
            raise ParameterError(f"gating must be 'sigmoid' or 'phase', got {gating!r}")
        self.alpha_y = check_positive("alpha_y", alpha_y)
        self.beta_y = self.alpha_y / 4.0
        self.alpha_z = check_positive("alpha_z", alpha_z)
        self.gating: Gating = gating
        self.goal_scaling = bool(goal_scaling)
        self.start = start
        self.goal = goal

        s = self.times / self.duration
        self.phase = np.exp(-self.alpha_z * s)
        centres = np.exp(-self.alpha_z * np.linspace(0.0, 1.0, self.n_basis))
        self.basis = GaussianBasis.on_phase(centres, overlap)
        sigmoid = 1.0 / (1.0 + np.exp(50.0 * (s - 0.9)))
        self.gate = sigmoid if gating == "sigmoid" else self.phase.copy()
        self._features = self.basis(self.phase) * self.gate[:, None]
        self._build_response()

    # -- linear response ---------------------------------------------------

    def _build_response(self) -> None:
        """Impulse responses of x, ẋ, ẍ to the forcing at each sample, and the free motion."""
        n, c = self.n_samples, self.dt / self.duration
        ab, a, tau2 = self.alpha_y * self.beta_y, self.alpha_y, self.duration**2
        rx = np.zeros((n, n))
        rv = np.zeros((n, n))  # v, i.e. τ ẋ
        px = np.zeros(n)  # free motion from x0 = 1 towards g = 0
        pv = np.zeros(n)
        px[0] = 1.0
        eye = np.eye(n)
        for i in range(n - 1):
            rv[i + 1] = rv[i] + c * (-ab * rx[i] - a * rv[i] + eye[i])
            rx[i + 1] = rx[i] + c * rv[i + 1]
            pv[i + 1] = pv[i] + c * (-ab * px[i] - a * pv[i])
            px[i + 1] = px[i] + c * pv[i + 1]
        self._rx = rx
        self._rxd = rv / self.duration
        self._rxdd = (-ab * rx - a * rv + eye) / tau2
        self._px, self._pxd, self._pxdd = px, pv / self.duration, (-ab * px - a * pv) / tau2

    @property
    def features(self) -> FloatArray:
        return self._features

    @property
    def weight_scale(self) -> FloatArray:
        scale = np.full(self.n_dims, self.alpha_y * self.beta_y)
        if self.goal_scaling:
            scale /= np.maximum(np.abs(self.goal - self.start), 1e-9)
        return scale

    def _amplitude(self) -> FloatArray:
        return (self.goal - self.start) if self.goal_scaling else np.ones(self.n_dims)

    def _trajectory(self, forcing: FloatArray) -> Trajectory:
        """``forcing`` (..., n_samples, n_dims) → trajectory, one matmul per quantity."""
        x0, g = self.start, self.goal
        x = self._px[:, None] * (x0 - g) + g + self._rx @ forcing
        xd = self._pxd[:, None] * (x0 - g) + self._rxd @ forcing
        xdd = self._pxdd[:, None] * (x0 - g) + self._rxdd @ forcing
        return Trajectory(self.times, x, xd, xdd)

    def rollout(self, weights: ArrayLike | None = None) -> Trajectory:
        w = self.check_weights(weights, per_step=False)
        forcing = np.einsum("ib,...db->...id", self._features, w) * self._amplitude()
        return self._trajectory(forcing)

    def rollout_stepwise(self, weights: ArrayLike) -> Trajectory:
        w = self.check_weights(weights, per_step=True)
        forcing = np.einsum("ib,...idb->...id", self._features, w) * self._amplitude()
        return self._trajectory(forcing)

    def stepper(self) -> DMPStepper:
        return DMPStepper(self)

    # -- learning from demonstration ----------------------------------------

    def fit(
        self,
        demos: Demonstration | list[Demonstration],
        *,
        regularization: float = 1e-6,
        keep_endpoints: bool = False,
    ) -> DMP:
        """Least-squares weights that reproduce the demonstrations' positions.

        Fits positions (not a target forcing term), through the exact discrete
        response, so the executed movement matches the data as closely as the
        basis allows. Start and goal become the demonstrations' mean first and
        last samples unless ``keep_endpoints``. Returns ``self``.
        """
        demos = as_demonstrations(demos)
        ys = np.stack([d.resampled(self.n_samples) for d in demos])
        if ys.shape[2] != self.n_dims:
            raise ParameterError(f"demonstrations have {ys.shape[2]} dims, DMP has {self.n_dims}")
        if not keep_endpoints:
            self.start = ys[:, 0].mean(axis=0)
            self.goal = ys[:, -1].mean(axis=0)
        free = self._px[:, None] * (self.start - self.goal) + self.goal
        target = (ys - free).mean(axis=0) / self._amplitude()  # (n_samples, n_dims)
        phi = self._rx @ self._features  # ∂x/∂w, (n_samples, n_basis)
        lhs = phi.T @ phi + regularization * np.trace(phi.T @ phi) * np.eye(self.n_basis)
        self.weights = np.linalg.solve(lhs, phi.T @ target).T
        return self


class DMPStepper(PrimitiveStepper):
    """Integrates the DMP one sample per call; allocation-free after construction."""

    def __init__(self, dmp: DMP):
        self._dmp = dmp
        self._c = dmp.dt / dmp.duration
        self._x = np.zeros(dmp.n_dims)
        self._v = np.zeros(dmp.n_dims)
        self._out = np.zeros(dmp.n_dims)
        self._vel = np.zeros(dmp.n_dims)
        self._f = np.zeros(dmp.n_dims)
        self._acc = np.zeros(dmp.n_dims)
        self._accel = np.zeros(dmp.n_dims)
        self.index = 0
        self.reset()

    def reset(self) -> None:
        self._x[:] = self._dmp.start
        self._v[:] = 0.0
        self.index = 0

    @property
    def velocity(self) -> FloatArray:
        return self._vel

    @property
    def acceleration(self) -> FloatArray:
        return self._accel

    def step(self, weights: FloatArray) -> FloatArray:
        d = self._dmp
        self._out[:] = self._x
        self._vel[:] = self._v
        self._vel /= d.duration
        if self.index < d.n_samples:
            np.matmul(weights, d.features[self.index], out=self._f)
            if d.goal_scaling:
                self._f *= d.goal - d.start
        else:
            self._f[:] = 0.0  # past the end: the spring settles on the goal
        # τ v̇ = α(β(g − x) − v) + f, in place
        np.subtract(d.goal, self._x, out=self._acc)
        self._acc *= d.beta_y
        self._acc -= self._v
        self._acc *= d.alpha_y
        self._acc += self._f
        np.divide(self._acc, d.duration**2, out=self._accel)  # ẍ = v̇/τ
        self._acc *= self._c
        self._v += self._acc
        np.multiply(self._v, self._c, out=self._acc)  # τ ẋ = v
        self._x += self._acc
        self.index += 1
        return self._out
