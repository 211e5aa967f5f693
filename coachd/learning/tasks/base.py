"""The task interface: cost of a roll-out (dmpbbo's Task) and its task-space view."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coachd.learning.primitive import LinearPrimitive
from coachd.learning.trajectory import Trajectory

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CostBreakdown:
    """Per-step cost r_t and its named components (each ``(..., n_samples)``)."""

    step_costs: FloatArray
    components: dict[str, FloatArray]

    @property
    def total(self) -> FloatArray:
        return self.step_costs.sum(axis=-1)

    def component_totals(self) -> dict[str, FloatArray]:
        return {k: v.sum(axis=-1) for k, v in self.components.items()}


class Task(ABC):
    """A learning problem: initial policy, cost, and the reference a teacher looks at."""

    #: names of the task-space axes the teacher corrects
    task_axes: tuple[str, ...]

    @abstractmethod
    def initial_primitive(self) -> LinearPrimitive: ...

    @abstractmethod
    def task_positions(self, x: FloatArray) -> FloatArray:
        """Policy outputs ``(..., n, n_dims)`` → task-space positions ``(..., n, n_task)``."""

    @abstractmethod
    def evaluate(self, trajectory: Trajectory) -> CostBreakdown: ...

    @property
    @abstractmethod
    def reference(self) -> object:
        """What a teacher compares the motion with."""
