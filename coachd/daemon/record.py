"""The record of one roll-out, in arrays allocated before it starts."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coachd.safety.limits import SafetyEvent

FloatArray = NDArray[np.float64]


@dataclass
class RolloutRecord:
    """Per-cycle samples of one roll-out (EXECUTING and SETTLING).

    ``version`` is the parameter version used at each cycle, so a learner can
    rebuild the step-wise parameters [w_m]_t actually executed.
    """

    index: int
    capacity: int
    n_joints: int
    n_task: int
    t: FloatArray = field(init=False)
    phase: FloatArray = field(init=False)
    q: FloatArray = field(init=False)  # measured
    qd: FloatArray = field(init=False)
    q_target: FloatArray = field(init=False)  # executor output
    q_command: FloatArray = field(init=False)  # after Ruckig and the gate
    qd_command: FloatArray = field(init=False)
    qdd_command: FloatArray = field(init=False)
    x_task: FloatArray = field(init=False)
    version: NDArray[np.int64] = field(init=False)
    lateness_ns: NDArray[np.int64] = field(init=False)
    settling: NDArray[np.bool_] = field(init=False)
    events: list[SafetyEvent] = field(default_factory=list)
    n: int = 0
    completed: bool = False  # False when a fault or stop ended it early

    def __post_init__(self) -> None:
        c, j = self.capacity, self.n_joints
        self.t = np.zeros(c)
        self.phase = np.zeros(c)
        self.q = np.zeros((c, j))
        self.qd = np.zeros((c, j))
        self.q_target = np.zeros((c, j))
        self.q_command = np.zeros((c, j))
        self.qd_command = np.zeros((c, j))
        self.qdd_command = np.zeros((c, j))
        self.x_task = np.zeros((c, self.n_task))
        self.version = np.zeros(c, dtype=np.int64)
        self.lateness_ns = np.zeros(c, dtype=np.int64)
        self.settling = np.zeros(c, dtype=bool)

    def reset(self, index: int) -> None:
        self.index = index
        self.n = 0
        self.completed = False
        self.events = []

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    def trimmed(self) -> dict[str, np.ndarray]:
        """Copies of the filled part, for whoever keeps the record."""
        n = self.n
        return {
            name: getattr(self, name)[:n].copy()
            for name in (
                "t",
                "phase",
                "q",
                "qd",
                "q_target",
                "q_command",
                "qd_command",
                "qdd_command",
                "x_task",
                "version",
                "lateness_ns",
                "settling",
            )
        }
