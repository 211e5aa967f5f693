"""COACH for movement primitives (paper Alg. 2) and its joint-space update (Alg. 3).

Pieces, each one job:

* :class:`CreditAssigner` — a FIFO of the recent (time, basis vector, policy
  output) samples; on advice at time t it returns Φ^cred, the basis vectors
  weighted by the human-delay density over their age, and the matching
  policy output (the action being corrected);
* :class:`HumanFeedbackModel` — H = Φᵀν per task dimension, SGD on
  (h − H), adaptive rate α = min(|H| + bias, 1);
* :class:`Coach` — Alg. 2 lines 10–20: advice → Δw, via a
  :class:`CartesianUpdate` (policy in task space, eq. 6) or a
  :class:`JointSpaceUpdate` (policy in joint space, Alg. 3: FK, add
  error_X, IK seeded at the credited joints, error_q = q̃ − q).

Human delay: TAMER's gamma-shaped reaction delay, approximated (as the paper
says) by a uniform density on a window of ages ``[delay_min, delay_max]``
seconds. Defaults 0.1–0.28 s follow the co-authors' public linear-RBF COACH
code (uniform on the 10 oldest of the last 15 steps at 50 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.robots.kinematics import Kinematics
from coachd.validation import as_finite_array, check_positive, check_range

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CoachConfig:
    """COACH constants (defaults and where each comes from: docs/learning.md)."""

    error_magnitude: tuple[float, ...] | float = 1.0  # e, per task dimension, task units
    beta: float = 0.4  # human-model learning rate
    bias: float = 0.05  # α = |H| + bias
    delay_min: float = 0.10  # credited ages, seconds
    delay_max: float = 0.28
    max_alpha: float = 1.0
    # c₀ of Alg. 2 line 14: the weight of g_t, the basis vector active when the press
    # arrives, added to the reaction-time window's (which sums to 1). The paper's basis
    # functions smooth a correction ahead of the pen; ours are narrower than a person's
    # reaction time, so without it a correction lands only where the person looked, behind
    # the pen (bench/letters_reach.py). 0: the window alone (the default; via-point, ball).
    credit_at_press: float = 0.0

    def __post_init__(self) -> None:
        e = np.atleast_1d(as_finite_array("error_magnitude", self.error_magnitude))
        if e.ndim != 1 or np.any(e <= 0):
            raise ParameterError(f"error_magnitude must be > 0 per dimension, got {e}")
        check_range("beta", self.beta, 0.0, 1.0)
        check_range("bias", self.bias, 0.0, 1.0)
        check_positive("delay_max", self.delay_max)
        if not 0.0 <= self.delay_min < self.delay_max:
            raise ParameterError(
                f"need 0 <= delay_min < delay_max, got {self.delay_min}, {self.delay_max}"
            )
        check_range("max_alpha", self.max_alpha, 1e-6, 10.0)
        check_range("credit_at_press", self.credit_at_press, 0.0, 10.0)

    def magnitudes(self, n_task: int) -> FloatArray:
        e = np.atleast_1d(np.asarray(self.error_magnitude, dtype=float))
        if e.size == 1:
            return np.full(n_task, e[0])
        if e.size != n_task:
            raise ParameterError(f"error_magnitude has {e.size} values for {n_task} task dims")
        return e


@dataclass(frozen=True)
class Credit:
    phi: FloatArray  # Φ^cred, (n_basis,)
    output: FloatArray  # credited policy output (joint or task vector)
    n_samples: int  # how many past samples received credit


# The sample "active at the press": the newest recorded one, if no older than this. In
# process it is the sample just run; the learner records the daemon's state messages, a few
# ms behind. A press after the movement ended has none (nothing is left to smooth ahead).
PRESS_SAMPLE_MAX_AGE = 0.1  # s


class CreditAssigner:
    """Ring buffer of past samples; allocation-free ``record``."""

    def __init__(
        self,
        n_basis: int,
        n_out: int,
        dt: float,
        delay_min: float,
        delay_max: float,
        at_press: float = 0.0,
    ):
        self.delay_min, self.delay_max = float(delay_min), float(delay_max)
        self.at_press = float(at_press)
        capacity = int(np.ceil(self.delay_max / dt)) + 2
        self._t = np.full(capacity, -np.inf)
        self._g = np.zeros((capacity, n_basis))
        self._y = np.zeros((capacity, n_out))
        self._head = 0

    def clear(self) -> None:
        self._t[:] = -np.inf
        self._head = 0

    def record(self, t: float, g: FloatArray, output: FloatArray) -> None:
        i = self._head
        self._t[i] = t
        self._g[i] = g
        self._y[i] = output
        self._head = (i + 1) % self._t.size

    def credit(self, t_advice: float) -> Credit | None:
        """Φ^cred for advice received at ``t_advice``; None if no sample is in the window.

        Advice may arrive after the movement has ended (a human's reaction
        delay outlasts a 0.5 s movement): the buffer still holds the samples.
        """
        age = t_advice - self._t
        mask = (age >= self.delay_min - 1e-9) & (age <= self.delay_max + 1e-9)
        n = int(mask.sum())
        if n == 0:
            return None
        c = mask / n  # uniform delay density
        phi = c @ self._g
        if self.at_press > 0.0:
            newest = (self._head - 1) % self._t.size
            # a press is stamped between two samples: the newest may be a step after it
            if abs(t_advice - self._t[newest]) <= PRESS_SAMPLE_MAX_AGE + 1e-9:
                phi = phi + self.at_press * self._g[newest]
        # the action corrected is the one the person saw: the window's
        return Credit(phi, c @ self._y, n)


class HumanFeedbackModel:
    """H(z) = Φᵀν, one row of ν per task dimension."""

    def __init__(self, n_task: int, n_basis: int, beta: float):
        self.nu = np.zeros((n_task, n_basis))
        self.beta = beta

    def predict(self, phi: FloatArray) -> FloatArray:
        return self.nu @ phi

    def learn(self, h: FloatArray, phi: FloatArray) -> FloatArray:
        """SGD step on the dimensions that were advised; returns H after the step."""
        active = h != 0
        err = (h - self.nu @ phi) * active
        self.nu += self.beta * err[:, None] * phi[None, :]
        return self.nu @ phi


class PolicyUpdate(Protocol):
    """Maps a task-space error at the credited sample to a weight change."""

    def delta_weights(self, error_x: FloatArray, credit: Credit) -> FloatArray: ...


class CartesianUpdate:
    """Policy in task space: Δw_d = error_X,d · Φ^cred · scale_d (eq. 6)."""

    def __init__(self, weight_scale: ArrayLike):
        self.scale = np.asarray(weight_scale, dtype=float)

    def delta_weights(self, error_x: FloatArray, credit: Credit) -> FloatArray:
        return (error_x * self.scale)[:, None] * credit.phi[None, :]


class JointSpaceUpdate:
    """Policy in joint space (Alg. 3): the task error is mapped through FK/IK.

    Line 2 of Alg. 3 takes q_t = Φ^credᵀw, exact for the ProMP form; for a
    DMP the weights drive a forcing term, so we use the joint positions that
    were really executed at the credited instants, weighted by the same
    credit — the same "expected action being corrected", for both forms.
    """

    def __init__(self, kinematics: Kinematics, weight_scale: ArrayLike, ik_iterations: int = 100):
        self.kin = kinematics
        self.scale = np.asarray(weight_scale, dtype=float)
        self.ik_iterations = ik_iterations
        self.last_ik_error = 0.0

    def delta_weights(self, error_x: FloatArray, credit: Credit) -> FloatArray:
        q = credit.output
        target = self.kin.fk(q) + error_x
        result = self.kin.ik(target, q, max_iter=self.ik_iterations)
        self.last_ik_error = result.error
        error_q = result.q - q
        return (error_q * self.scale)[:, None] * credit.phi[None, :]


@dataclass
class AdviceOutcome:
    """What one piece of advice did (for logs, telemetry and tests)."""

    t: float
    h: FloatArray
    H: FloatArray
    alpha: FloatArray
    error_x: FloatArray
    delta_w: FloatArray
    credited_samples: int


@dataclass
class Coach:
    """Alg. 2: turns binary advice h ∈ {−1, 0, +1}ⁿ into weight changes."""

    n_task: int
    n_basis: int
    n_out: int
    dt: float
    update: PolicyUpdate
    config: CoachConfig = field(default_factory=CoachConfig)

    def __post_init__(self) -> None:
        self.e = self.config.magnitudes(self.n_task)
        self.model = HumanFeedbackModel(self.n_task, self.n_basis, self.config.beta)
        self.credit = CreditAssigner(
            self.n_basis,
            self.n_out,
            self.dt,
            self.config.delay_min,
            self.config.delay_max,
            self.config.credit_at_press,
        )

    @property
    def credit_window(self) -> tuple[float, float]:
        """The credited ages (delay_min, delay_max) in seconds."""
        return (self.config.delay_min, self.config.delay_max)

    def reconfigure(self, config: CoachConfig) -> None:
        """New constants between roll-outs; what the human model learned so far is kept."""
        nu = self.model.nu.copy()
        self.config = config
        self.__post_init__()
        self.model.nu[:] = nu

    def record(self, t: float, g: FloatArray, output: FloatArray) -> None:
        """Call once per executed sample with its basis vector and policy output."""
        self.credit.record(t, g, output)

    def begin_rollout(self) -> None:
        self.credit.clear()

    def can_credit(self, t: float) -> bool:
        """Would advice received at ``t`` be credited to a recorded sample? (PS roll-outs.)"""
        return self.credit.credit(t) is not None

    def advise(self, t: float, h: ArrayLike) -> AdviceOutcome | None:
        """Advice received at time ``t``; returns the update, or None if nothing to credit."""
        h = as_finite_array("advice h", h, (self.n_task,))
        if np.any((h != -1) & (h != 0) & (h != 1)):
            raise ParameterError(f"advice h must hold only -1, 0, +1, got {h}")
        if not np.any(h):
            return None
        credit = self.credit.credit(t)
        if credit is None:
            return None
        H = self.model.learn(h, credit.phi)
        alpha = np.minimum(np.abs(H) + self.config.bias, self.config.max_alpha)
        error_x = h * self.e * alpha
        delta_w = self.update.delta_weights(error_x, credit)
        return AdviceOutcome(t, h, H, alpha, error_x, delta_w, credit.n_samples)
