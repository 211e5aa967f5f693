"""Plain data for sampled trajectories and demonstrations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.validation import as_finite_array

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Trajectory:
    """Positions, velocities and accelerations on the time grid ``t``.

    ``x``, ``xd`` and ``xdd`` have shape ``(..., len(t), n_dims)``; leading
    axes index a batch of roll-outs.
    """

    t: FloatArray
    x: FloatArray
    xd: FloatArray
    xdd: FloatArray


@dataclass(frozen=True)
class Demonstration:
    """A recorded movement: samples ``x`` (n, n_dims) at times ``t`` (n,), like a camera track."""

    t: FloatArray
    x: FloatArray

    def __post_init__(self) -> None:
        t = as_finite_array("demonstration.t", self.t, (None,))
        x = as_finite_array("demonstration.x", self.x)
        if x.ndim == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[0] != t.shape[0]:
            raise ParameterError(
                f"demonstration.x must have shape (len(t), n_dims), got {x.shape} for {t.shape[0]} "
                "time stamps"
            )
        if t.shape[0] < 2 or np.any(np.diff(t) <= 0):
            raise ParameterError("demonstration.t must hold at least 2 strictly increasing times")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "x", x)

    def resampled(self, n_samples: int) -> FloatArray:
        """Positions at ``n_samples`` instants equally spaced over the demonstration's span.

        Different demonstrations of one skill take different times; this maps
        each onto the primitive's normalised phase before regression.
        """
        s = (self.t - self.t[0]) / (self.t[-1] - self.t[0])
        grid = np.linspace(0.0, 1.0, n_samples)
        return np.stack([np.interp(grid, s, self.x[:, d]) for d in range(self.x.shape[1])], axis=1)


def as_demonstrations(
    demos: Demonstration | list[Demonstration] | ArrayLike,
) -> list[Demonstration]:
    if isinstance(demos, Demonstration):
        return [demos]
    if isinstance(demos, list | tuple) and demos and isinstance(demos[0], Demonstration):
        return list(demos)
    raise ParameterError("expected a Demonstration or a list of Demonstrations")


def min_jerk(start: ArrayLike, goal: ArrayLike, t: ArrayLike) -> FloatArray:
    """Minimum-jerk positions from ``start`` to ``goal`` over the span of ``t``."""
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    t = np.asarray(t, dtype=float)
    s = (t - t[0]) / (t[-1] - t[0])
    shape = (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    return start + (goal - start) * shape
