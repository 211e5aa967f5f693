"""Ball-in-a-cup learning runs in this process: PS (PI²), COACH, or the hybrid (Alg. 4).

The same pieces the learner process runs — :class:`~coachd.learning.hybrid.HybridLearner`
over :class:`~coachd.learning.policy_search.PI2`, :class:`~coachd.learning.coach.Coach`
with the Cartesian update (eq. 6) — around a roll-out that steps the MuJoCo
toy in lock-step with the policy's samples, so that a correction changes the
cup's motion for the rest of the movement, and the simulated person sees the
ball as it moves.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from coachd.bus.messages import Observation
from coachd.errors import ParameterError
from coachd.learning.coach import AdviceOutcome, CartesianUpdate, Coach, CoachConfig
from coachd.learning.experiment import LearnerSettings, make_updater
from coachd.learning.hybrid import (
    MAX_REJECTIONS,
    HybridConfig,
    HybridLearner,
    RolloutMode,
    RolloutPlan,
)
from coachd.learning.promp import ProMP
from coachd.learning.rollout import RolloutResult
from coachd.learning.tasks.ball_in_cup import (
    ADAPT_FROM,
    BALL_BODY,
    GAIN_REFERENCE,
    RIM_BODY,
    BallInCupTask,
    BallPath,
    LimitUse,
    Outcome,
)
from coachd.learning.tasks.ball_in_cup_demo import demonstration_policy
from coachd.learning.tasks.ball_in_cup_teacher import BallInCupSpectator, SpectatorConfig
from coachd.learning.teachers import Advice

FloatArray = NDArray[np.float64]
Method = Literal["ps", "hybrid", "coach"]
Start = Literal["demo", "scratch"]


#: what one weight's exploration may move the ball's landing point: eq. 9's width 1/√α
#: (10 cm at α = 100 m⁻²); beyond ~2/√α its reward is flat (< 0.02) and PI² cannot rank
#: the roll-outs. Measured on the demonstrations (16 noisy roll-outs each, seeds 0 and 1):
#: 1 cm per weight moves the landing 16-20 cm rms, 5 mm 7 cm, 2.5 mm 4-5 cm.
EXPLORATION_STD = 0.005


#: PI²'s exploration starts at EXPLORATION_STD and then follows the roll-outs (PI²-CMA,
#: :class:`~coachd.learning.policy_search.PI2`), the same for PS alone and the hybrid: it
#: widens from a still policy, where larger swings are the better roll-outs (5 mm per
#: weight lifts the ball 0.1-0.5 mm), and narrows around a policy that catches, where
#: the annealed noise still missed half the time (docs/ball_in_cup.md)
EXPLORATION: Literal["anneal", "adapt"] = "adapt"


def planned_updates(rollouts: int, config: HybridConfig | None = None) -> int:
    """PI² updates in a run of ``rollouts`` (the first after K, then every K − reused)."""
    cfg = config or HybridConfig()
    k, reuse = cfg.rollouts_per_update, cfg.reuse
    return 1 + max(0, -(-(rollouts - k) // (k - reuse))) if rollouts >= k else 1


def ball_in_cup_settings(planned_rollouts: int | None = None) -> LearnerSettings:
    """Learning constants for this task (sources and reasons in docs/benchmarks.md).

    PI² as in the via-point benchmark (K = 10, 5 reused, eliteness 10); the
    exploration std 5 mm of the rim per weight: the landing spread that
    eq. 9 can still rank (:data:`EXPLORATION_STD`), from where it adapts to
    the roll-outs (:data:`EXPLORATION`; with ``exploration="anneal"`` it
    decays linearly to 10 % over the run, Schaal's PI² schedule, so
    ``planned_rollouts`` sets its length; without it over 100 updates). The
    hybrid judges corrections against PS's own gains (:data:`GAIN_REFERENCE`), and its
    exploration adapts from its guided roll-outs too (:data:`ADAPT_FROM`). COACH's
    e = 5 cm, about the big cup's radius — a press moves the cup by up to a
    cup's size. The credit window is the person's response delay (paper
    §3.2.4: "the probability that characterizes the human response delay"):
    here a choice among arrow keys about a fast ball, 0.35–0.50 s, not the
    0.10–0.28 s of the via-point teachers' simple reactions.
    """
    anneal = 100 if planned_rollouts is None else planned_updates(planned_rollouts)
    return LearnerSettings(
        exploration_std=EXPLORATION_STD,
        anneal_updates=anneal,
        exploration=EXPLORATION,
        adapt_from=ADAPT_FROM,
        hybrid=HybridConfig(gain_reference=GAIN_REFERENCE),
        coach=CoachConfig(error_magnitude=0.05, delay_min=0.35, delay_max=0.50),
    )


class PlanCheck(Protocol):
    """What a run asks of the daemon's planning (:class:`coachd.daemon.dry_run.DaemonPreview`):
    None where the daemon accepts the weights, else its refusal."""

    def plan(self, weights: NDArray[np.float64]) -> str | None:
        """A roll-out's policy."""
        ...

    def correct(self, weights: NDArray[np.float64], keep: int) -> str | None:
        """A correction of the running roll-out, keeping its samples up to ``keep``."""
        ...


@dataclass(kw_only=True)
class BallRollout(RolloutResult):
    """A :class:`RolloutResult` (the same advice bookkeeping and sample) with the ball's story."""

    outcome: Outcome
    path: BallPath
    limits: LimitUse
    refused_corrections: int = 0  # corrections the daemon's preview refused (not executed)


def execute_ball_rollout(
    primitive: ProMP,
    task: BallInCupTask,
    plan: RolloutPlan,
    *,
    teacher: BallInCupSpectator | None = None,
    coach: Coach | None = None,
    episode: int = 0,
    preview: PlanCheck | None = None,
) -> BallRollout:
    """One roll-out: step the policy and the physics together; the person watches and presses.

    ``preview``: the daemon's planner, which accepted ``plan`` already; a guided roll-out's
    correction is planned by it too, and one it refuses is not executed — the daemon plays
    on the newest version it accepted, and the learner falls back to it (as
    :meth:`coachd.learner.service.LearnerService._on_ack` on an ``unsafe`` refusal).
    """
    n, dt = primitive.n_samples, primitive.dt
    guided = plan.mode == RolloutMode.COACH and coach is not None
    w = plan.weights.copy()
    w_steps = np.empty((n, *primitive.layout.shape))
    feats = primitive.features
    stepper = primitive.stepper()
    sim = task.simulation()
    sim.begin(w @ feats[0])
    advice: list[Advice] = []
    updates: list[AdviceOutcome] = []
    if teacher is not None:
        teacher.begin_episode(episode)
    if coach is not None:
        coach.begin_rollout()
    # a PS roll-out's corrections (as rollout.execute_rollout): credited and applied to the
    # weights it ran, never to its movement — the next, guided roll-out starts from them
    after = np.zeros_like(w)
    refused = 0
    sample = 0  # the policy sample executing (a correction keeps the samples up to it)
    moving = True  # after the movement a correction no longer reaches the daemon's plan

    def take(t: float) -> None:
        nonlocal w, after, refused
        if teacher is None:
            return
        touching = bool(sim.hits) and sim.hits[-1] > t - dt
        for got in teacher.observe(t, sim.ball_now(), sim.rim_now(), touching):
            advice.append(got)
            if coach is None:
                continue
            outcome = coach.advise(got.t, got.h)
            if outcome is None:
                continue
            updates.append(outcome)
            if guided:
                corrected = w + outcome.delta_w
                if preview is not None and moving and preview.correct(corrected, sample):
                    refused += 1  # the daemon refused it: the movement plays on unchanged
                    continue
                w = corrected
            else:
                after = after + outcome.delta_w

    for i in range(n):
        t = primitive.times[i]
        sample = i
        w_steps[i] = w
        x = stepper.step(w)
        sim.step_to(x, stepper.velocity)
        if coach is not None:
            coach.record(t, feats[i], x)
        take(t)
    # settling: the cup held at the last sample while a ball in flight lands; presses
    # still in flight arrive (and are credited to the movement's last samples, if any
    # is within the credit window)
    t = primitive.times[-1]
    moving = False
    for _ in range(round(task.settle / dt)):
        sim.hold(dt)
        t += dt
        take(t)
    path = sim.path()
    breakdown, out = task.cost_of(path, n)
    return BallRollout(
        plan=plan,
        trajectory=primitive.rollout_stepwise(w_steps),
        params=primitive.layout.flatten(w_steps),
        final_weights=w + after,
        cost=breakdown,
        advice=advice,
        updates=updates,
        presses=teacher.presses if teacher is not None else 0,
        outcome=out,
        path=path,
        limits=dataclasses.replace(sim.limits),
        refused_corrections=refused,
    )


@dataclass(frozen=True)
class BallInCupRun:
    """Per roll-out records of one learning run."""

    cost: FloatArray  # executed roll-out's cost (−reward)
    caught: NDArray[np.bool_]
    presses: FloatArray
    guided: NDArray[np.bool_]
    peak: FloatArray  # ball's highest point above the rim, m
    velocity_use: FloatArray  # max joint speed / limit
    acceleration_use: FloatArray
    tracking: FloatArray  # largest joint lag behind the policy (the motion filter's clipping), rad
    # the policy after each roll-out — the mean w^[k] (PS, hybrid) or the carried weights
    # (COACH) — executed without exploration or advice: what a lab would keep if it stopped
    policy_cost: FloatArray
    policy_caught: NDArray[np.bool_]
    # plans the daemon's preview refused before this roll-out ran (planned anew), and
    # corrections of it refused (the movement went on with the last accepted weights)
    refused_plans: FloatArray
    refused_corrections: FloatArray
    initial_cost: float  # the starting policy, noise-free
    final_cost: float  # the final mean policy, noise-free
    final_caught: bool
    wall_time: float

    def first_catch(self) -> float:
        hit = np.nonzero(self.caught)[0]
        return float(hit[0] + 1) if hit.size else float("nan")

    def reliable_from(self, window: int = 10, needed: int = 9) -> float:
        """First roll-out (1-based) from which >= ``needed`` of the next ``window`` catch."""
        return _reliable_from(self.caught, window, needed)

    def policy_first_catch(self) -> float:
        hit = np.nonzero(self.policy_caught)[0]
        return float(hit[0] + 1) if hit.size else float("nan")

    def policy_reliable_from(self, window: int = 10, needed: int = 9) -> float:
        """First roll-out after which the policy catches in >= ``needed`` of the next ``window``."""
        return _reliable_from(self.policy_caught, window, needed)


def _reliable_from(caught: NDArray[np.bool_], window: int, needed: int) -> float:
    """First index (1-based) from which >= ``needed`` of the next ``window`` are True."""
    c = caught.astype(int)
    if c.size < window:
        return float("nan")
    sums = np.convolve(c, np.ones(window, dtype=int), mode="valid")
    hit = np.nonzero(sums >= needed)[0]
    return float(hit[0] + 1) if hit.size else float("nan")


def start_policy(task: BallInCupTask, start: Start, seed: int) -> ProMP:
    if start == "demo":
        return demonstration_policy(task, seed)
    if start == "scratch":
        return task.initial_primitive()
    raise ParameterError(f"unknown start {start!r}; use 'demo' or 'scratch'")


def spectator_for(task: BallInCupTask, seed: int, config: SpectatorConfig | None = None):
    cfg = config or SpectatorConfig()
    cfg = dataclasses.replace(cfg, seed=seed + 10_000, use_rim_cue=task.cup == "small")
    return BallInCupSpectator(cfg, task.toy.cup.inner_radius)


def run_ball_in_cup(
    task: BallInCupTask,
    *,
    method: Method,
    start: Start,
    n_rollouts: int,
    seed: int,
    settings: LearnerSettings | None = None,
    teacher_config: SpectatorConfig | None = None,
    preview: PlanCheck | None = None,
) -> BallInCupRun:
    """PS alone, COACH alone (every roll-out corrected, weights carried), or the hybrid.

    ``preview``: the daemon's planning (the benchmark passes
    :meth:`coachd.daemon.dry_run.DaemonPreview.ball_in_cup`). Every plan and every guided
    correction goes through it first; a refused plan is not executed and is handled as the
    learner process handles the daemon's refusal
    (:meth:`coachd.learner.service.LearnerService._on_ack`): a refused guided plan drops its
    carried corrections (the hybrid continues from w^[k], COACH alone from the last accepted
    weights), the roll-out is planned anew, and after ``MAX_REJECTIONS`` refusals in a row
    the noise-free mean runs. None: the task's own motion filter clips what exceeds the
    limits (the runs before this check existed).
    """
    if method not in ("ps", "hybrid", "coach"):
        raise ParameterError(f"unknown method {method!r}; use 'ps', 'hybrid' or 'coach'")
    settings = settings or ball_in_cup_settings(n_rollouts)
    rng = np.random.default_rng(seed)
    primitive = start_policy(task, start, seed)
    updater = make_updater(primitive, settings)
    advised = method != "ps"
    judged: dict[bytes, Outcome] = {}  # noise-free outcomes of the policies evaluated

    def policy_outcome(w: FloatArray) -> Outcome:
        """A policy executed without exploration or advice, on the task's model."""
        key = w.tobytes()
        if key not in judged:
            if len(judged) > 64:  # PS/hybrid: the mean changes once per update
                judged.clear()
            plain = RolloutPlan(-1, RolloutMode.POLICY_SEARCH, w)
            judged[key] = execute_ball_rollout(primitive, task, plain).outcome
        return judged[key]

    # as the learner process builds it: its hybrid judges a guided roll-out's corrections
    # by the policy's cost on the task's model (start against end weights)
    learner = HybridLearner(
        primitive.layout,
        updater,
        dataclasses.replace(settings.hybrid, human_guidance=advised),
        policy_cost=lambda w: policy_outcome(np.ascontiguousarray(w)).cost,
    )
    coach = (
        Coach(
            3,
            primitive.n_basis,
            3,
            primitive.dt,
            CartesianUpdate(primitive.weight_scale),
            settings.coach,
        )
        if advised
        else None
    )
    teacher = spectator_for(task, seed, teacher_config) if advised else None
    t0 = time.perf_counter()
    weights = primitive.weights
    accepted_carry = weights.copy()  # COACH alone: the last weights the daemon accepted
    initial = policy_outcome(weights)
    records: dict[str, list[float]] = {
        k: []
        for k in (
            "cost",
            "caught",
            "presses",
            "guided",
            "peak",
            "vel",
            "acc",
            "track",
            "policy_cost",
            "policy_caught",
            "refused_plans",
            "refused_corrections",
        )
    }
    for m in range(n_rollouts):
        refusals = 0
        while True:  # as the learner process plans a roll-out until the daemon accepts one
            if refusals >= MAX_REJECTIONS:  # the learner's fall-back: the noise-free mean
                if method == "coach":
                    plan = RolloutPlan(m, RolloutMode.COACH, accepted_carry)
                else:
                    plan = RolloutPlan(m, RolloutMode.POLICY_SEARCH, learner.mean_weights)
            elif method == "coach":
                plan = RolloutPlan(m, RolloutMode.COACH, weights)
            else:
                plan = learner.plan(rng)
            if preview is None or preview.plan(plan.weights) is None:
                break
            refusals += 1
            if refusals > MAX_REJECTIONS:
                raise ParameterError(
                    f"roll-out {m + 1}: the daemon refuses even the fall-back policy; "
                    "the learner would wait for a person"
                )
            if plan.mode is RolloutMode.COACH:  # its carried corrections are unsafe
                if method == "coach":
                    weights = accepted_carry
                else:
                    learner.drop_carry()
        if method == "coach":
            accepted_carry = plan.weights.copy()
        result = execute_ball_rollout(
            primitive, task, plan, teacher=teacher, coach=coach, episode=m, preview=preview
        )
        if method == "coach":
            weights = result.final_weights
        else:
            learner.finish(
                result.sample(), advice_used=result.advice_used, final_weights=result.final_weights
            )
            weights = learner.mean_weights
        o, p = result.outcome, policy_outcome(weights)
        for key, value in (
            ("cost", o.cost),
            ("caught", o.caught),
            ("presses", result.presses),
            ("guided", plan.mode == RolloutMode.COACH),
            ("peak", o.peak_height),
            ("vel", result.limits.velocity),
            ("acc", result.limits.acceleration),
            ("track", result.limits.tracking),
            ("policy_cost", p.cost),
            ("policy_caught", p.caught),
            ("refused_plans", refusals),
            ("refused_corrections", result.refused_corrections),
        ):
            records[key].append(float(value))
    final = policy_outcome(weights)
    return BallInCupRun(
        np.array(records["cost"]),
        np.array(records["caught"], dtype=bool),
        np.array(records["presses"]),
        np.array(records["guided"], dtype=bool),
        np.array(records["peak"]),
        np.array(records["vel"]),
        np.array(records["acc"]),
        np.array(records["track"]),
        np.array(records["policy_cost"]),
        np.array(records["policy_caught"], dtype=bool),
        np.array(records["refused_plans"]),
        np.array(records["refused_corrections"]),
        initial.cost,
        final.cost,
        bool(final.caught),
        time.perf_counter() - t0,
    )


def observations_from_path(path: BallPath, t0: float, first_frame: int = 0) -> list[Observation]:
    """The tracker frames a motion-capture system would have streamed for ``path``.

    What the simulation publishes on the bus: one :class:`Observation` per
    mocap sample, the rim centre as ``cup_rim`` and the ball as ``ball``,
    ``captured_at`` = ``t0`` + the sample's time.
    """
    tracked = np.ones(2, dtype=bool)
    return [
        Observation(
            frame=first_frame + i,
            captured_at=t0 + float(path.t[i]),
            bodies=(BALL_BODY, RIM_BODY),
            positions=np.stack([path.ball[i], path.rim[i]]),
            tracked=tracked,
        )
        for i in range(path.t.size)
    ]
