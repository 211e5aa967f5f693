"""Policy Search with simultaneous human guidance (paper Alg. 4).

:class:`HybridLearner` is the learner's state machine, independent of who
executes the roll-outs (this process for benchmarks, the control daemon for
a robot):

* ``plan()`` says how the next roll-out explores: PS noise around the current
  mean w^[k], or COACH — starting from the weights the previous corrected
  roll-out (COACH or PS) ended with ([w_{m+1}]_1 = [w_m]_T), or from w^[k] at
  the start of an iteration. Never both in one roll-out.
* ``finish()`` takes the evaluated roll-out (the step-wise parameters [w_m]_t
  really executed and their costs) and, when the batch is complete, runs the
  Policy Search update over the new and the reused best samples.
* HumanGuidance follows whether advice was *used*: off by default; on for
  the next roll-out when, in this one, a COACH update was applied; off
  otherwise. The paper's implementation switches it on for any press; then
  a person slower than the credit window, or one pressing between
  movements, keeps every roll-out guided while nothing is applied, and
  Policy Search starves on re-runs of the unchanged mean.
* A press during a PS roll-out corrects *that* roll-out. The movement
  itself is never changed (exploration sources are never mixed within a
  roll-out, and its sample stays a pure PS sample), but the corrections are
  applied to the weights it ran, [w_m]_T = w^[k] + ε_m + Δw, and the next,
  guided roll-out starts from them — as after a COACH roll-out (line 6).
  The person judged the noisy roll-out it saw, not the mean: starting the
  guided roll-out from the unchanged w^[k] made it re-run the mean, which
  the person then often found on target (52-64 % of guided roll-outs
  applied nothing, a wasted roll-out each and a zero-noise sample that
  dilutes the PI² step). But the PS noise ε_m is not the person's choice:
  where the model rates w^[k] + Δw better than w^[k] + ε_m + Δw, the
  correction is carried without the noise (``_carried``), so that PI² does
  not move the mean onto a noise vector only because a correction rode on it.
* PS exploration noise anneals by PS roll-outs: each update advances the
  noise schedule by the share of its new roll-outs that explored by noise.
* Advice must earn its roll-out (our addition, so that bad advice costs at
  most a few roll-outs): a roll-out's corrections are judged, before a
  guided roll-out is spent on them, by what they did to the policy it ran —
  the model cost (``policy_cost``) of its end weights [w_m]_T against the
  weights it started from and against w^[k]. Worse than its start
  (*harmful*): not carried, and guidance is suspended until the next update,
  then for 2, 4, ... updates (at most ``max_suspension``) while corrections
  keep failing. Not ``min_gain`` better than both (*no gain*: e.g. a press
  credited past the movement's end, where the policy has no effect): not
  carried, guidance off, no penalty. With ``gain_reference="exploration"``
  "better" means more than this update's PS roll-outs gained over w^[k]
  (for a task whose cost has no natural zero). Better (*helped*): carried, and a
  suspension is lifted. Without a model, a guided roll-out's own cost is
  compared with the median of the samples the next update weighs. A
  person's useful corrections pass; a slow, wrong, random or over-eager one
  is left to Policy Search.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.policy_search.base import PolicyUpdater, Sample, best_samples
from coachd.learning.primitive import ParameterLayout
from coachd.validation import as_finite_array

FloatArray = NDArray[np.float64]
# plans the daemon refuses in a row before the learner runs the noise-free mean instead
# (previewed safe before): exploration that keeps leaving the limits must not stall a run
MAX_REJECTIONS = 10


class RolloutMode(StrEnum):
    POLICY_SEARCH = "ps"
    COACH = "coach"


class Verdict(StrEnum):
    """What a roll-out's corrections did to the policy it ran (on the task's model)."""

    HELPED = "helped"  # better than its start and than w^[k] by min_gain: carried, guided next
    NO_GAIN = "no_gain"  # not worse, not clearly better: dropped, guidance off, no penalty
    HARMFUL = "harmful"  # worse than its start: dropped, guidance suspended
    UNJUDGED = "unjudged"  # no model to tell (or the paper's rule): carried


@dataclass(frozen=True)
class HybridConfig:
    rollouts_per_update: int = 10  # K: samples per PS update, reused ones included
    reuse: int = 5  # best samples of the last update carried into the next
    human_guidance: bool = True  # False: plain Policy Search, advice is ignored
    max_suspension: int = 16  # updates; 0: corrections are not judged, never suspended (paper)
    # a correction must cut the model cost by this share to be worth a guided roll-out: PS
    # noise moves it by tens of %, a press credited past the movement's end by < 0.5 %
    min_gain: float = 0.01
    # what a correction's gain is measured against before it earns a guided roll-out:
    # "relative" — min_gain × |the cost it beats| (a positive cost whose optimum is 0: the
    # via-points, the letters); "exploration" — what this update's PS roll-outs gained over
    # w^[k] (median, at least 0): a guided roll-out takes a PS roll-out's place, so it must
    # promise more. For a cost without a natural zero, or nearly flat where learning starts
    # (ball-in-a-cup: signed, eq. 10 second-order in the swing near a still policy)
    gain_reference: Literal["relative", "exploration"] = "relative"
    # where a PS roll-out's corrections Δw are carried from (``_carried``): "better" of the
    # two below on the model; "rollout" (w^[k] + ε_m + Δw) or "mean" (w^[k] + Δw) always —
    # the two fixed rules are kept for the comparison in bench/viapoint_carry.py
    carry_from: Literal["better", "rollout", "mean"] = "better"

    def __post_init__(self) -> None:
        if self.rollouts_per_update < 2:
            raise ParameterError("rollouts_per_update must be >= 2")
        if not 0 <= self.reuse < self.rollouts_per_update:
            raise ParameterError("reuse must satisfy 0 <= reuse < rollouts_per_update")
        if self.max_suspension < 0:
            raise ParameterError("max_suspension must be >= 0")
        if not 0.0 <= self.min_gain < 1.0:
            raise ParameterError("min_gain must satisfy 0 <= min_gain < 1")
        if self.gain_reference not in ("relative", "exploration"):
            raise ParameterError(
                f"gain_reference must be 'relative' or 'exploration', got {self.gain_reference!r}"
            )
        if self.carry_from not in ("better", "rollout", "mean"):
            raise ParameterError("carry_from must be 'better', 'rollout' or 'mean'")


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
        policy_cost: Callable[[FloatArray], float] | None = None,
    ):
        """``policy_cost(weights)``: the noise-free cost of a policy on the task's model."""
        self.layout = layout
        self.policy_cost = policy_cost
        self.updater = updater
        self.config = config or HybridConfig()
        self.human_guidance = False
        self.rollouts = 0
        self.failed_guidance = 0  # guided roll-outs in a row that were not competitive
        self.suspended_until = 0  # no guided roll-out before this many updates
        self._carry: FloatArray | None = None
        self._mean_cost_at, self._mean_cost_value = -1, 0.0  # cache of the mean's model cost
        self._costs: dict[bytes, float] = {}  # model costs evaluated in this ``finish``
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

    @property
    def guidance_suspended(self) -> bool:
        return self.updater.n_updates < self.suspended_until

    def plan(self, rng: np.random.Generator) -> RolloutPlan:
        if self.human_guidance and self.config.human_guidance and not self.guidance_suspended:
            start = self._carry if self._carry is not None else self.updater.mean
            return RolloutPlan(self.rollouts, RolloutMode.COACH, self.layout.unflatten(start))
        noisy = self.updater.exploration(rng)
        return RolloutPlan(self.rollouts, RolloutMode.POLICY_SEARCH, self.layout.unflatten(noisy))

    def finish(
        self, sample: Sample, *, advice_used: bool, final_weights: ArrayLike | None = None
    ) -> bool:
        """Record an evaluated roll-out; returns True when it completed an update.

        ``advice_used``: a COACH update was applied in this roll-out (to the
        movement, or — a PS roll-out — to the weights it ran, after it) — it
        sets HumanGuidance for the next roll-out. ``final_weights`` are [w_m]_T:
        the weights with every correction of this roll-out, including advice that
        arrived after the movement ended; for a PS roll-out, its noisy weights
        plus its corrections (the next guided roll-out starts from them).
        """
        if sample.params.shape[1] != self.layout.size:
            raise ParameterError(
                f"sample has {sample.params.shape[1]} parameters, policy has {self.layout.size}"
            )
        self.rollouts += 1
        self._costs.clear()
        end = (
            sample.params[-1]
            if final_weights is None
            else self.layout.flatten(
                as_finite_array("final_weights", final_weights, self.layout.shape)
            )
        )
        corrected = not np.array_equal(sample.params[0], end)  # advice changed the weights
        judged = corrected and self.config.max_suspension > 0
        if judged and not sample.guided and self.policy_cost is not None:
            end = self._carried(sample.params[0], end)
        verdict = self._judge(sample, end) if judged else Verdict.UNJUDGED
        self._batch.append(sample)
        if verdict is Verdict.HARMFUL:
            self.failed_guidance += 1
            span = min(2 ** (self.failed_guidance - 1), self.config.max_suspension)
            self.suspended_until = self.updater.n_updates + span
            self._carry = None
        elif verdict is Verdict.NO_GAIN:  # not worth a roll-out, but no harm done either
            self._carry = None
        elif sample.guided or corrected:  # a PS roll-out's own corrections start the next
            if verdict is Verdict.HELPED:
                self.failed_guidance = 0
                self.suspended_until = 0
            self._carry = end.copy()
        used = bool(advice_used) and verdict in (Verdict.HELPED, Verdict.UNJUDGED)
        self.human_guidance = used and not self.guidance_suspended
        k, reuse = self.config.rollouts_per_update, self.config.reuse
        needed = k if self.updater.n_updates == 0 else k - reuse
        if len(self._batch) < needed:
            return False
        samples = self._batch + self._reused
        explored = sum(not s.guided for s in self._batch) / len(self._batch)
        self.updater.update(samples, exploration_share=explored)
        self._reused = best_samples(samples, reuse)
        self._batch = []
        self._carry = None  # Alg. 4 line 2: a new iteration starts from w^[k]
        return True

    def _carried(self, noisy: FloatArray, end: FloatArray) -> FloatArray:
        """The weights a PS roll-out's corrections Δw = end − noisy are carried with.

        The person corrected the noisy roll-out they saw, so Δw fits w^[k] + ε_m best
        — but carried from there, the guided roll-out repeats its parent's PS noise
        ε_m. It is the best sample of its batch (the model already rated it better
        than w^[k]), PI² puts up to all of the update's weight on it, and w^[k+1] takes
        ε_m, where Policy Search alone averages the noise of several elites.
        The noise in directions the via point does not care about stays in the
        mean as acceleration cost, which late Policy Search removes slowly: the
        hybrid ended with a higher final cost than PS alone under a wrong teacher
        (10 DoF, +0.3·10⁻²). So Δw goes to whichever of w^[k] + ε_m and w^[k] the
        model rates better with it (then judged as before: against the roll-out the
        person saw, and against w^[k]).
        """
        rule = self.config.carry_from
        if rule == "rollout":
            return end
        from_mean = self.updater.mean + (end - noisy)
        if rule == "mean" or self._cost_of(from_mean) < self._cost_of(end):
            return from_mean
        return end

    def _judge(self, sample: Sample, end: FloatArray) -> Verdict:
        """What did this roll-out's corrections do to the policy it ran?"""
        if self.policy_cost is not None:
            start_cost, end_cost = self._cost_of(sample.params[0]), self._cost_of(end)
            if end_cost > start_cost:
                return Verdict.HARMFUL
            # worth a roll-out only if clearly better than what it started from AND than the
            # mean w^[k] Policy Search explores around: a PS roll-out's noisy start is usually
            # worse than the mean, and a correction credited where the policy has no effect
            # (past the movement's end, where the DMP's gate has closed) changes nothing
            best = min(start_cost, self._mean_cost())
            needed = self._needed_gain(sample, best)
            return Verdict.HELPED if best - end_cost > needed else Verdict.NO_GAIN
        if not sample.guided:  # a PS roll-out's cost says nothing of corrections made after it
            return Verdict.UNJUDGED
        others = [s.total_cost for s in self._batch + self._reused]
        helped = not others or sample.total_cost <= float(np.median(others))
        return Verdict.HELPED if helped else Verdict.HARMFUL

    def _needed_gain(self, sample: Sample, best: float) -> float:
        """How much better than ``best`` a correction must make the policy (see HybridConfig)."""
        if self.config.gain_reference == "relative":
            # |best|: "1 % better" of a negative cost is a lower one, never a higher one
            return self.config.min_gain * abs(best)
        explored = [s for s in (*self._batch, sample) if not s.guided]
        if not explored:
            return 0.0
        mean = self._mean_cost()
        return max(0.0, float(np.median([mean - s.total_cost for s in explored])))

    def _cost_of(self, flat: FloatArray) -> float:
        """The model cost of these weights, each evaluated once per ``finish`` (a model
        roll-out can be a physics simulation)."""
        assert self.policy_cost is not None
        key = flat.tobytes()
        if key not in self._costs:
            self._costs[key] = self.policy_cost(self.layout.unflatten(flat))
        return self._costs[key]

    def _mean_cost(self) -> float:
        """The model cost of w^[k], once per update."""
        if self._mean_cost_at != self.updater.n_updates:
            self._mean_cost_value = self._cost_of(self.updater.mean)
            self._mean_cost_at = self.updater.n_updates
        return self._mean_cost_value

    # -- checkpoint -------------------------------------------------------------

    def state_arrays(self) -> dict[str, FloatArray]:
        """The learner state as named arrays (no pickle; see coachd.learner.checkpoint)."""
        out = {f"updater.{k}": v for k, v in self.updater.state_arrays().items()}
        out["hybrid.flags"] = np.array(
            [self.human_guidance, self.rollouts, self.failed_guidance, self.suspended_until],
            dtype=np.int64,
        )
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
        self._mean_cost_at = -1  # the mean changed under the cache
        flags = state["hybrid.flags"]
        self.human_guidance, self.rollouts = bool(flags[0]), int(flags[1])
        # checkpoints from before the suspension rule hold two flags
        self.failed_guidance = int(flags[2]) if flags.size > 2 else 0
        self.suspended_until = int(flags[3]) if flags.size > 3 else 0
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
