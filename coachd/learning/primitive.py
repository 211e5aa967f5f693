"""What every movement primitive offers the learners and the daemon.

Both primitives are linear in their weights ``w`` of shape ``(n_dims,
n_basis)``: each output dimension has its own weight row over a shared basis
``g(z_t)``. ``features[i]`` is g at sample i — the ∂x_t/∂w of the paper's
eq. 5 up to the scalar ``weight_scale`` (see :attr:`LinearPrimitive.weight_scale`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.trajectory import Trajectory
from coachd.validation import as_finite_array

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ParameterLayout:
    """One flat parameter vector with a named block per output dimension.

    Flat index ``d * n_basis + b`` is weight b of dimension ``dims[d]``.
    """

    dims: tuple[str, ...]
    n_basis: int

    @property
    def size(self) -> int:
        return len(self.dims) * self.n_basis

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.dims), self.n_basis)

    def block(self, name: str) -> slice:
        try:
            d = self.dims.index(name)
        except ValueError:
            raise ParameterError(
                f"no parameter block {name!r}; blocks: {list(self.dims)}"
            ) from None
        return slice(d * self.n_basis, (d + 1) * self.n_basis)

    def flatten(self, weights: ArrayLike) -> FloatArray:
        w = as_finite_array("weights", weights)
        if w.shape[-2:] != self.shape:
            raise ParameterError(f"weights: expected trailing shape {self.shape}, got {w.shape}")
        return w.reshape(*w.shape[:-2], self.size)

    def unflatten(self, flat: ArrayLike) -> FloatArray:
        f = as_finite_array("flat parameters", flat)
        if f.shape[-1:] != (self.size,):
            raise ParameterError(f"flat parameters: expected length {self.size}, got {f.shape}")
        return f.reshape(*f.shape[:-1], *self.shape)


class PrimitiveStepper(ABC):
    """Step-wise execution: one call per control cycle, weights may change between calls.

    ``step(w)`` returns the position for the current sample computed with the
    weights ``w``, then advances. Calling it with ``W[i]`` for i = 0, 1, … gives
    exactly ``primitive.rollout_stepwise(W)``. After the last sample it holds
    the final position (the daemon's settling phase).
    """

    index: int

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def step(self, weights: FloatArray) -> FloatArray: ...

    @property
    @abstractmethod
    def velocity(self) -> FloatArray:
        """Velocity of the sample returned by the last ``step``."""

    @property
    @abstractmethod
    def acceleration(self) -> FloatArray:
        """Acceleration of the sample returned by the last ``step``."""


class LinearPrimitive(ABC):
    """Common state of DMPs and ProMPs: time grid, basis features, weights."""

    def __init__(self, dims: tuple[str, ...], n_basis: int, duration: float, dt: float):
        if not dims or len(set(dims)) != len(dims):
            raise ParameterError(f"dims must be unique names, got {dims}")
        if int(n_basis) < 1:
            raise ParameterError(f"n_basis must be >= 1, got {n_basis}")
        if not (np.isfinite(duration) and np.isfinite(dt) and 0 < dt <= duration):
            raise ParameterError(f"need 0 < dt <= duration, got dt={dt}, duration={duration}")
        self.layout = ParameterLayout(tuple(dims), int(n_basis))
        self.duration = float(duration)
        self.n_samples = round(duration / dt) + 1
        self.dt = self.duration / (self.n_samples - 1)
        self.times = np.linspace(0.0, self.duration, self.n_samples)
        self._weights = np.zeros(self.layout.shape)

    @property
    def dims(self) -> tuple[str, ...]:
        return self.layout.dims

    @property
    def n_dims(self) -> int:
        return len(self.layout.dims)

    @property
    def n_basis(self) -> int:
        return self.layout.n_basis

    @property
    def weights(self) -> FloatArray:
        """Current weights, shape ``(n_dims, n_basis)`` (a copy)."""
        return self._weights.copy()

    @weights.setter
    def weights(self, value: ArrayLike) -> None:
        self._weights = as_finite_array("weights", value, self.layout.shape).copy()

    def get_flat(self) -> FloatArray:
        return self.layout.flatten(self._weights)

    def set_flat(self, flat: ArrayLike) -> None:
        self._weights = self.layout.unflatten(flat).copy()

    def check_weights(self, weights: ArrayLike | None, *, per_step: bool) -> FloatArray:
        if weights is None:
            return self._weights
        w = as_finite_array("weights", weights)
        tail = (self.n_samples, *self.layout.shape) if per_step else self.layout.shape
        if w.shape[w.ndim - len(tail) :] != tail or w.ndim < len(tail):
            kind = "per-step weights" if per_step else "weights"
            raise ParameterError(f"{kind}: expected trailing shape {tail}, got {w.shape}")
        return w

    @property
    @abstractmethod
    def features(self) -> FloatArray:
        """Basis vectors g_t at every sample, shape ``(n_samples, n_basis)``."""

    @property
    @abstractmethod
    def weight_scale(self) -> FloatArray:
        """Per-dimension factor from a position change to the weight change that makes it.

        1 for the ProMP form (x = gᵀw). For a DMP, weights drive a forcing
        term, and a forcing change of α·β·δ shifts the spring's equilibrium
        by δ, so COACH's Δw (given in task units) is multiplied by this.
        """

    @abstractmethod
    def rollout(self, weights: ArrayLike | None = None) -> Trajectory:
        """Whole trajectory for constant weights ``(..., n_dims, n_basis)`` (vectorised)."""

    @abstractmethod
    def rollout_stepwise(self, weights: ArrayLike) -> Trajectory:
        """Whole trajectory for per-step weights ``(..., n_samples, n_dims, n_basis)``."""

    @abstractmethod
    def stepper(self) -> PrimitiveStepper: ...
