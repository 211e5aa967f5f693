"""Policy Search with simultaneous human guidance (paper Alg. 4).

:class:`HybridLearner` is the learner's state machine, independent of who
executes the roll-outs (this process for benchmarks, the control daemon for
a robot):

* ``plan()`` says how the next roll-out explores: PS noise around the current
  mean w^[k], or COACH — starting from the weights the previous corrected
  roll-out ended with ([w_{m+1}]_1 = [w_m]_T), or from w^[k] at the start of
  an iteration. Never both in one roll-out.
* ``finish()`` takes the evaluated roll-out (the step-wise parameters [w_m]_t
  really executed and their costs) and, when the batch is complete, runs the
  Policy Search update over the new and the reused best samples.
* HumanGuidance behaves as in the paper's implementation: off by default,
  switched on when the teacher advised during a roll-out, off again for the
  roll-out after one without advice. Advice during a PS roll-out is not
  applied (exploration sources are never mixed) but turns guidance on.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.policy_search.base import PolicyUpdater, Sample, best_samples
from coachd.learning.primitive import ParameterLayout
from coachd.validation import as_finite_array

FloatArray = NDArray[np.float64]


class RolloutMode(StrEnum):
    POLICY_SEARCH = "ps"
    COACH = "coach"


@dataclass(frozen=True)
class HybridConfig:
    rollouts_per_update: int = 10  # K: samples per PS update, reused ones included
    reuse: int = 5  # best samples of the last update carried into the next
    human_guidance: bool = True  # False: plain Policy Search, advice is ignored

    def __post_init__(self) -> None:
        if self.rollouts_per_update < 2:
            raise ParameterError("rollouts_per_update must be >= 2")
        if not 0 <= self.reuse < self.rollouts_per_update:
            raise ParameterError("reuse must satisfy 0 <= reuse < rollouts_per_update")


@dataclass(frozen=True)
class RolloutPlan:
    index: int  # 0-based roll-out count
    mode: RolloutMode
    weights: FloatArray  # (n_dims, n_basis) to start the roll-out with


class HybridLearner:
    def __init__(
        self,
        layout: ParameterLayout,
        updater: PolicyUpdater,
        config: HybridConfig | None = None,
    ):
        self.layout = layout
        self.updater = updater
        self.config = config or HybridConfig()
        self.human_guidance = False
        self.rollouts = 0
        self._carry: FloatArray | None = None
        self._batch: list[Sample] = []
        self._reused: list[Sample] = []

    @property
    def mean_weights(self) -> FloatArray:
        return self.layout.unflatten(self.updater.mean)

    @property
    def n_updates(self) -> int:
        return self.updater.n_updates

    def drop_carry(self) -> None:
        """Forget the corrected weights (they were refused): the next plan explores by PS."""
        self._carry = None
        self.human_guidance = False

    def plan(self, rng: np.random.Generator) -> RolloutPlan:
        if self.human_guidance and self.config.human_guidance:
            start = self._carry if self._carry is not None else self.updater.mean
            return RolloutPlan(self.rollouts, RolloutMode.COACH, self.layout.unflatten(start))
        noisy = self.updater.exploration(rng)
        return RolloutPlan(self.rollouts, RolloutMode.POLICY_SEARCH, self.layout.unflatten(noisy))

    def finish(
        self, sample: Sample, *, advised: bool, final_weights: ArrayLike | None = None
    ) -> bool:
        """Record an evaluated roll-out; returns True when it completed an update.

        ``final_weights`` are [w_m]_T of a corrected roll-out, including
        advice that arrived after the movement ended.
        """
        if sample.params.shape[1] != self.layout.size:
            raise ParameterError(
                f"sample has {sample.params.shape[1]} parameters, policy has {self.layout.size}"
            )
        self.rollouts += 1
        self._batch.append(sample)
        if sample.guided:
            last = (
                sample.params[-1]
                if final_weights is None
                else self.layout.flatten(
                    as_finite_array("final_weights", final_weights, self.layout.shape)
                )
            )
            self._carry = last.copy()
        self.human_guidance = bool(advised)
        k, reuse = self.config.rollouts_per_update, self.config.reuse
        needed = k if self.updater.n_updates == 0 else k - reuse
        if len(self._batch) < needed:
            return False
        samples = self._batch + self._reused
        self.updater.update(samples)
        self._reused = best_samples(samples, reuse)
        self._batch = []
        self._carry = None  # Alg. 4 line 2: a new iteration starts from w^[k]
        return True

    # -- checkpoint -------------------------------------------------------------

    def state_arrays(self) -> dict[str, FloatArray]:
        """The learner state as named arrays (no pickle; see coachd.learner.checkpoint)."""
        out = {f"updater.{k}": v for k, v in self.updater.state_arrays().items()}
        out["hybrid.flags"] = np.array([self.human_guidance, self.rollouts], dtype=np.int64)
        if self._carry is not None:
            out["hybrid.carry"] = self._carry.copy()
        for group, samples in (("batch", self._batch), ("reused", self._reused)):
            for i, s in enumerate(samples):
                out[f"hybrid.{group}.{i}.params"] = s.params
                out[f"hybrid.{group}.{i}.costs"] = s.step_costs
                out[f"hybrid.{group}.{i}.guided"] = np.array(s.guided)
        return out

    def load_state_arrays(self, state: dict[str, FloatArray]) -> None:
        self.updater.load_state_arrays(
            {k.removeprefix("updater."): v for k, v in state.items() if k.startswith("updater.")}
        )
        flags = state["hybrid.flags"]
        self.human_guidance, self.rollouts = bool(flags[0]), int(flags[1])
        self._carry = state["hybrid.carry"].copy() if "hybrid.carry" in state else None
        for group in ("batch", "reused"):
            samples = []
            i = 0
            while f"hybrid.{group}.{i}.params" in state:
                samples.append(
                    Sample(
                        state[f"hybrid.{group}.{i}.params"],
                        state[f"hybrid.{group}.{i}.costs"],
                        bool(state[f"hybrid.{group}.{i}.guided"]),
                    )
                )
                i += 1
            setattr(self, f"_{group}", samples)
