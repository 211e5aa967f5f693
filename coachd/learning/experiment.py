"""One learning run in this process: task + method + teacher → learning curve.

This is what the demo and the benchmarks call; the learner process wraps
the same :class:`~coachd.learning.hybrid.HybridLearner` and
:class:`~coachd.learning.coach.Coach`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from coachd.errors import ParameterError
from coachd.learning.coach import CartesianUpdate, Coach, CoachConfig, JointSpaceUpdate
from coachd.learning.hybrid import HybridConfig, HybridLearner, RolloutMode, RolloutPlan
from coachd.learning.paused import PauseConfig, execute_paused
from coachd.learning.policy_search import PI2, PIBB, NoiseSchedule, PolicyUpdater
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.promp import ProMP
from coachd.learning.reaction import DelayWindowEstimator, RolloutRecord
from coachd.learning.rollout import execute_rollout
from coachd.learning.tasks.letters import DrawingArm, LetterTask
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import SimulatedTeacher, Teacher, TeacherConfig, ViaPointTeacher

FloatArray = NDArray[np.float64]
Method = Literal["ps", "hybrid", "coach"]
UpdaterName = Literal["pi2", "pibb"]


@dataclass(frozen=True)
class LearnerSettings:
    """Learning constants; via-point defaults (sources in docs/learning.md)."""

    updater: UpdaterName = "pi2"
    exploration_std: float = 0.1  # in the primitive's output units (rad), × weight_scale
    anneal_updates: int = 100
    # PI²'s exploration: "anneal" — Schaal's schedule over anneal_updates; "adapt" — the
    # reward-weighted step size of the samples (PI²-CMA per dimension, see PI2)
    exploration: Literal["anneal", "adapt"] = "anneal"
    # what "adapt" adapts from: the noise-explored samples, or all, human-guided ones
    # included (PI2.adapt_from; ball-in-a-cup's hybrid)
    adapt_from: Literal["explored", "all"] = "explored"
    eliteness: float = 10.0
    hybrid: HybridConfig = field(default_factory=HybridConfig)
    coach: CoachConfig = field(default_factory=lambda: CoachConfig(error_magnitude=0.2))
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    # "fixed": COACH's delay window as configured (a default, or a person's calibration);
    # "online": estimated from the roll-outs (coachd.learning.reaction.DelayWindowEstimator)
    delay_window: Literal["fixed", "online"] = "online"


@dataclass(frozen=True)
class LearningCurve:
    """Noise-free cost of the mean policy after every update."""

    rollouts: FloatArray  # roll-outs executed when the cost was measured (0 = initial)
    cost: FloatArray
    components: dict[str, FloatArray]
    presses: FloatArray  # key presses per roll-out
    guided: NDArray[np.bool_]  # per roll-out: explored by COACH?
    wall_time: float
    # (roll-out, delay_min, delay_max): the credit window in use from that roll-out on
    windows: tuple[tuple[int, float, float], ...] = ()
    corrected: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    # per roll-out: a guided one that ran the unchanged mean w^[k] and applied nothing
    reran_mean: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def relative(self) -> FloatArray:
        return self.cost / self.cost[0]

    def at_rollout(self, n: int) -> float:
        """Relative cost of the policy in force after ``n`` roll-outs."""
        i = int(np.searchsorted(self.rollouts, n, side="right")) - 1
        return float(self.relative[max(i, 0)])

    def rollouts_to(self, reduction: float) -> float:
        """First roll-out count with the cost down by ``reduction`` (0.95 = 95 %); NaN if never."""
        hit = np.nonzero(self.relative <= 1.0 - reduction)[0]
        return float(self.rollouts[hit[0]]) if hit.size else float("nan")


def make_updater(primitive: LinearPrimitive, settings: LearnerSettings) -> PolicyUpdater:
    std = settings.exploration_std * primitive.weight_scale
    noise = NoiseSchedule(tuple(std), anneal_updates=settings.anneal_updates)
    args = (primitive.layout, primitive.features, primitive.get_flat(), noise)
    if settings.updater == "pi2":
        adapt = settings.exploration == "adapt"
        return PI2(
            *args,
            eliteness=settings.eliteness,
            adapt_exploration=adapt,
            adapt_from=settings.adapt_from,
        )
    if settings.updater == "pibb":
        return PIBB(*args, eliteness=settings.eliteness)
    raise ParameterError(f"unknown updater {settings.updater!r}; use 'pi2' or 'pibb'")


def viapoint_coach(task: ViaPointTask, primitive: LinearPrimitive, config: CoachConfig) -> Coach:
    """COACH for the via-point task: direct for the 1-DoF point, Alg. 3 for arms."""
    if task.n_dofs == 1 or task.policy_space == "cartesian":
        update = CartesianUpdate(primitive.weight_scale)
    else:
        update = JointSpaceUpdate(task.kinematics(), primitive.weight_scale)
    return Coach(
        len(task.task_axes), primitive.n_basis, primitive.n_dims, primitive.dt, update, config
    )


def run_viapoint(
    task: ViaPointTask,
    *,
    method: Method,
    n_rollouts: int,
    seed: int,
    settings: LearnerSettings | None = None,
    teacher: Teacher | None = None,
) -> LearningCurve:
    """PI² (or PI-BB) alone, the hybrid, or COACH alone, with a simulated via-point teacher.

    ``"coach"`` runs every roll-out with COACH and no Policy Search, carrying
    the corrected weights from one roll-out to the next (the paper's §4
    learner, and the baseline that shows what PS filters out).
    """
    import time

    if method not in ("ps", "hybrid", "coach"):
        raise ParameterError(f"unknown method {method!r}; use 'ps', 'hybrid' or 'coach'")
    settings = settings or LearnerSettings()
    rng = np.random.default_rng(seed)
    primitive = task.initial_primitive()
    updater = make_updater(primitive, settings)

    def policy_cost(w: FloatArray) -> float:
        return float(task.evaluate(primitive.rollout(w)).total)

    advised = method != "ps"
    learner = HybridLearner(
        primitive.layout,
        updater,
        dataclasses.replace(settings.hybrid, human_guidance=advised),
        policy_cost=policy_cost,
    )
    coach = viapoint_coach(task, primitive, settings.coach) if advised else None
    if not advised:
        teacher = None
    elif teacher is None:
        cfg = settings.teacher
        teacher = ViaPointTeacher(dataclasses.replace(cfg, seed=seed + 10_000))

    estimator = (
        DelayWindowEstimator(
            lambda cfg: viapoint_coach(task, primitive, cfg), policy_cost, settings.coach
        )
        if coach is not None and settings.delay_window == "online"
        else None
    )
    windows = [(0, *coach.credit_window)] if coach is not None else []

    t0 = time.perf_counter()
    weights = primitive.weights
    first = task.evaluate(primitive.rollout(weights))
    rollouts, costs = [0], [float(first.total)]
    comps = {k: [float(v)] for k, v in first.component_totals().items()}
    presses, guided, corrected, reran_mean = [], [], [], []
    for m in range(n_rollouts):
        if method == "coach":
            plan = RolloutPlan(m, RolloutMode.COACH, weights)
        else:
            plan = learner.plan(rng)
        result = execute_rollout(primitive, task, plan, teacher=teacher, coach=coach, episode=m)
        presses.append(result.presses)
        guided.append(plan.mode == RolloutMode.COACH)
        corrected.append(bool(result.updates))
        reran_mean.append(
            guided[-1] and not result.updates and np.array_equal(plan.weights, learner.mean_weights)
        )
        if estimator is not None and coach is not None and result.advice:
            changed = estimator.observe(
                RolloutRecord(
                    primitive.times,
                    primitive.features,
                    result.trajectory.x,
                    [(a.t, a.h) for a in result.advice],
                    plan.weights,
                )
            )
            if changed is not None:
                lo, hi = changed
                coach.reconfigure(dataclasses.replace(coach.config, delay_min=lo, delay_max=hi))
                windows.append((m + 1, lo, hi))
        if method == "coach":
            weights = result.final_weights
            measured = True
        else:
            measured = learner.finish(
                result.sample(), advice_used=result.advice_used, final_weights=result.final_weights
            )
            weights = learner.mean_weights
        if measured:
            ev = task.evaluate(primitive.rollout(weights))
            rollouts.append(m + 1)
            costs.append(float(ev.total))
            for k, v in ev.component_totals().items():
                comps[k].append(float(v))
    return LearningCurve(
        np.array(rollouts, dtype=float),
        np.array(costs),
        {k: np.array(v) for k, v in comps.items()},
        np.array(presses, dtype=float),
        np.array(guided, dtype=bool),
        time.perf_counter() - t0,
        tuple(windows),
        np.array(corrected, dtype=bool),
        np.array(reran_mean, dtype=bool),
    )


@dataclass(frozen=True)
class CoachRun:
    """Errors of the corrected policy after each episode (index 0: before any)."""

    errors: FloatArray
    presses: FloatArray  # key presses per episode
    weights: list[FloatArray]  # policy weights after each episode (index 0: initial)
    paths: list[FloatArray]  # executed pen paths, same indexing
    worst_ik_residual: float


def coach_letter(
    task: LetterTask,
    policy: ProMP,
    teacher: SimulatedTeacher,
    arm: DrawingArm,
    *,
    n_episodes: int,
    config: CoachConfig | None = None,
    pause: PauseConfig | None = None,
) -> CoachRun:
    """COACH alone on a letter policy (paper §6.1): n episodes of corrections.

    The teacher watches the pen target (the 3-DoF arm and the UR5 reach every
    point of the letters exactly; the worst IK residual is reported), and
    each episode's error is measured on the executed path of the corrected
    policy. With ``pause`` the episodes follow the paused-path protocol
    (:mod:`coachd.learning.paused`): a press holds the pen until the person
    has seen its correction.
    """
    config = config or CoachConfig(error_magnitude=0.05)
    coach = Coach(2, policy.n_basis, 2, policy.dt, CartesianUpdate(policy.weight_scale), config)
    w = policy.weights
    path, worst = arm.execute(policy.rollout(w).x)
    errors, presses, weights, paths = [task.error(path)], [], [w.copy()], [path]
    for episode in range(n_episodes):
        if pause is not None:
            held = execute_paused(
                policy, task, w, teacher=teacher, coach=coach, episode=episode, config=pause
            )
            w, n_presses = held.final_weights, held.presses
        else:
            plan = RolloutPlan(episode, RolloutMode.COACH, w)
            result = execute_rollout(
                policy, task, plan, teacher=teacher, coach=coach, episode=episode
            )
            w, n_presses = result.final_weights, result.presses
        path, residual = arm.execute(policy.rollout(w).x)
        worst = max(worst, residual)
        errors.append(task.error(path))
        presses.append(n_presses)
        weights.append(w.copy())
        paths.append(path)
    return CoachRun(np.array(errors), np.array(presses, dtype=float), weights, paths, worst)
