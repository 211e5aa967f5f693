"""ProMP-style linear primitive x_t = g(z_t)ᵀ w (paper eq. 4).

The phase is linear in time, z = t / duration, with a normalised Gaussian
basis whose centres span the phase plus half a spacing at each end.
``fit`` regresses one weight set per demonstration (ridge) and keeps their
mean as the executed policy and their covariance as the ProMP distribution;
the letter-writing policies of the paper use the mean only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.basis import GaussianBasis
from coachd.learning.primitive import LinearPrimitive, PrimitiveStepper
from coachd.learning.trajectory import Demonstration, Trajectory, as_demonstrations

FloatArray = NDArray[np.float64]


class ProMP(LinearPrimitive):
    def __init__(
        self,
        dims: Sequence[str],
        *,
        duration: float,
        dt: float,
        n_basis: int = 20,
        overlap: float = 0.6,
    ):
        super().__init__(tuple(dims), n_basis, duration, dt)
        self.phase = self.times / self.duration
        self.overlap = float(overlap)
        # Centres reach half a spacing past both ends: a normalised basis centred
        # exactly on 0 and 1 cannot hold the end points (10x larger error there).
        margin = 0.5 / max(self.n_basis - 1, 1)
        centres = np.linspace(-margin, 1.0 + margin, self.n_basis)
        self.basis = GaussianBasis.on_phase(centres, overlap)
        self._features = self.basis(self.phase)
        # Derivatives of the basis on the grid (second-order accurate), for ẋ and ẍ.
        self._dfeat = np.gradient(self._features, self.dt, axis=0, edge_order=2)
        self._ddfeat = np.gradient(self._dfeat, self.dt, axis=0, edge_order=2)
        self.covariance: FloatArray | None = None

    @property
    def features(self) -> FloatArray:
        return self._features

    @property
    def weight_scale(self) -> FloatArray:
        return np.ones(self.n_dims)

    def _trajectory(self, spec: str, w: FloatArray) -> Trajectory:
        x = np.einsum(spec, self._features, w)
        xd = np.einsum(spec, self._dfeat, w)
        xdd = np.einsum(spec, self._ddfeat, w)
        return Trajectory(self.times, x, xd, xdd)

    def rollout(self, weights: ArrayLike | None = None) -> Trajectory:
        return self._trajectory("ib,...db->...id", self.check_weights(weights, per_step=False))

    def rollout_stepwise(self, weights: ArrayLike) -> Trajectory:
        return self._trajectory("ib,...idb->...id", self.check_weights(weights, per_step=True))

    def stepper(self) -> ProMPStepper:
        return ProMPStepper(self)

    def fit(
        self, demos: Demonstration | list[Demonstration], *, regularization: float = 1e-6
    ) -> ProMP:
        """Ridge regression per demonstration; mean → weights, spread → covariance."""
        demos = as_demonstrations(demos)
        ys = np.stack([d.resampled(self.n_samples) for d in demos])  # (K, n, D)
        if ys.shape[2] != self.n_dims:
            raise ParameterError(f"demonstrations have {ys.shape[2]} dims, ProMP has {self.n_dims}")
        g = self._features
        gram = g.T @ g
        lhs = gram + regularization * np.trace(gram) * np.eye(self.n_basis)
        w = np.linalg.solve(lhs, np.einsum("ib,kid->bkd", g, ys).reshape(self.n_basis, -1))
        per_demo = w.reshape(self.n_basis, len(demos), self.n_dims).transpose(1, 2, 0)
        self.weights = per_demo.mean(axis=0)
        flat = per_demo.reshape(len(demos), -1)
        if len(demos) > 1:
            self.covariance = np.cov(flat, rowvar=False) + 1e-10 * np.eye(flat.shape[1])
        else:
            self.covariance = None
        return self


class ProMPStepper(PrimitiveStepper):
    def __init__(self, promp: ProMP):
        self._p = promp
        self._out = np.zeros(promp.n_dims)
        self._vel = np.zeros(promp.n_dims)
        self._accel = np.zeros(promp.n_dims)
        self.index = 0

    def reset(self) -> None:
        self.index = 0

    @property
    def velocity(self) -> FloatArray:
        return self._vel

    @property
    def acceleration(self) -> FloatArray:
        return self._accel

    def step(self, weights: FloatArray) -> FloatArray:
        i = min(self.index, self._p.n_samples - 1)
        np.matmul(weights, self._p.features[i], out=self._out)
        if self.index < self._p.n_samples - 1:
            np.matmul(weights, self._p._dfeat[i], out=self._vel)
            np.matmul(weights, self._p._ddfeat[i], out=self._accel)
        else:
            self._vel[:] = 0.0
            self._accel[:] = 0.0
        self.index += 1
        return self._out
