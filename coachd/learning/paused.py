"""A correction roll-out in which a press pauses the drawing (letters, in process).

In the paper's protocol the pen keeps moving while the person corrects it:
a press arrives a reaction time (0.35-0.5 s) after the miss was seen, when
the pen is elsewhere, and the correction lands behind the pen, where the
person cannot see it until the next episode (``bench/letters_reach.py``).

Here a press that COACH applies also stops the pen's phase: the pen target
holds at the phase it had when the press arrived, while the clock, the
person and the credit assigner go on. The first press of a stop is credited
as usual (its reaction-time window holds the stretch where the person saw
the miss). Every later press of that stop is credited to the held phase: the
samples the learner recorded during the pause all carry its basis vector.
The pen then moves at once by the correction, the person sees it a look
later and presses again, or not. The drawing resumes ``resume_after``
seconds after the last applied press — an interface constant, longer than a
look plus a reaction, so the person has seen the last correction before the
pen goes on. This is the "paused path" the letters' limits ask for; the
daemon has no phase hold, so it is an in-process protocol only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from coachd.errors import ParameterError
from coachd.learning.coach import AdviceOutcome, Coach
from coachd.learning.promp import ProMP
from coachd.learning.tasks.letters import LetterTask
from coachd.learning.teachers import Advice, PathReference, Teacher
from coachd.validation import check_positive

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PauseConfig:
    """The paused-path interface's constants."""

    resume_after: float = 1.0  # s after the last applied press
    max_stop: float = 5.0  # s: one stop never holds the pen longer
    max_episode: float = 10.0  # × the letter's duration: the episode's clock ends there

    def __post_init__(self) -> None:
        check_positive("resume_after", self.resume_after)
        check_positive("max_stop", self.max_stop)
        if self.max_episode < 1.0:
            raise ParameterError(f"max_episode must be >= 1 (× duration), got {self.max_episode}")


@dataclass
class PausedResult:
    final_weights: FloatArray
    advice: list[Advice]
    updates: list[AdviceOutcome]
    presses: int
    stops: int  # how many times a press held the pen
    paused_s: float  # total time the pen was held
    phases: list[float]  # the pen's phase time (s) when each applied press arrived


def execute_paused(
    policy: ProMP,
    task: LetterTask,
    weights: FloatArray,
    *,
    teacher: Teacher,
    coach: Coach,
    episode: int = 0,
    config: PauseConfig | None = None,
) -> PausedResult:
    """One episode of the paused-path protocol; returns the corrected weights."""
    cfg = config or PauseConfig()
    n, dt = policy.n_samples, policy.dt
    feats = policy.features
    reference = _check(task.reference)
    w = np.array(weights, dtype=float)
    teacher.begin_episode(episode)
    coach.begin_rollout()
    advice: list[Advice] = []
    updates: list[AdviceOutcome] = []
    phases: list[float] = []
    i, t, held = 0, 0.0, 0.0
    stops, paused, stop_started, last_applied = 0, False, 0.0, -np.inf
    t_end = cfg.max_episode * policy.duration
    x = np.empty(policy.n_dims)
    while t <= t_end:
        g = feats[min(i, n - 1)]
        np.matmul(w, g, out=x)
        coach.record(t, g, x)
        # the person follows the letter as drawn: the reference's clock stops with the pen
        seen = replace(reference, times=reference.times + held) if held else reference
        got = teacher.observe(t, task.task_positions(x[None])[0], seen)
        if got is not None:
            advice.append(got)
            outcome = coach.advise(got.t, got.h)
            if outcome is not None:
                updates.append(outcome)
                phases.append(float(policy.times[min(i, n - 1)]))
                w += outcome.delta_w
                last_applied = t
                if not paused and i < n - 1:
                    paused, stop_started, stops = True, t, stops + 1
        if paused and (t - last_applied >= cfg.resume_after or t - stop_started >= cfg.max_stop):
            paused = False
        if paused:
            held += dt
        elif i < n - 1:
            i += 1
        elif teacher.latest_delivery <= t:
            break  # drawn, and every press in flight has arrived
        t += dt
    return PausedResult(w, advice, updates, teacher.presses, stops, held, phases)


def _check(reference: object) -> PathReference:
    if not isinstance(reference, PathReference):
        raise ParameterError("the paused path needs a task with a PathReference (a letter)")
    return reference
