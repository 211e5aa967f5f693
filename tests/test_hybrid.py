import numpy as np
import pytest

from coachd.learning.experiment import LearnerSettings, make_updater, run_viapoint, viapoint_coach
from coachd.learning.hybrid import HybridConfig, HybridLearner, RolloutMode
from coachd.learning.policy_search import Sample
from coachd.learning.rollout import execute_rollout
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import TeacherConfig, ViaPointTeacher


def learner_for(task, settings=None):
    settings = settings or LearnerSettings()
    prim = task.initial_primitive()
    learner = HybridLearner(prim.layout, make_updater(prim, settings), HybridConfig(10, 5, True))
    return prim, learner


def test_human_guidance_flag_follows_the_papers_rule():
    task = ViaPointTask(n_dofs=2)
    prim, learner = learner_for(task)
    rng = np.random.default_rng(0)
    n, p = prim.n_samples, prim.layout.size
    plain = Sample(np.tile(prim.get_flat(), (n, 1)), np.ones(n))
    assert learner.plan(rng).mode == RolloutMode.POLICY_SEARCH  # off by default
    learner.finish(plain, advised=True)  # the teacher pressed a key during a PS roll-out
    plan = learner.plan(rng)
    assert plan.mode == RolloutMode.COACH
    np.testing.assert_allclose(plan.weights, learner.mean_weights)  # w_1 = w^[k]
    corrected_final = prim.weights + 1.0
    learner.finish(
        Sample(np.zeros((n, p)), np.ones(n), guided=True),
        advised=True,
        final_weights=corrected_final,
    )
    plan = learner.plan(rng)
    assert plan.mode == RolloutMode.COACH
    np.testing.assert_allclose(plan.weights, corrected_final)  # [w_{m+1}]_1 = [w_m]_T
    learner.finish(Sample(np.zeros((n, p)), np.ones(n), guided=True), advised=False)
    assert learner.plan(rng).mode == RolloutMode.POLICY_SEARCH  # no advice → off next time


def test_ps_mode_never_follows_advice_and_updates_after_k_then_k_minus_reuse():
    task = ViaPointTask(n_dofs=2)
    prim, learner = learner_for(task)
    n = prim.n_samples
    updates = [
        learner.finish(
            Sample(np.tile(prim.get_flat(), (n, 1)), np.full(n, float(i))), advised=False
        )
        for i in range(20)
    ]
    assert [i + 1 for i, u in enumerate(updates) if u] == [10, 15, 20]
    assert learner.n_updates == 3


def test_coach_rollout_is_evaluated_with_the_weights_really_executed():
    task = ViaPointTask(n_dofs=2)
    prim, learner = learner_for(task)
    settings = LearnerSettings()
    coach = viapoint_coach(task, prim, settings.coach)
    # a quick teacher, so that some advice lands while the arm still moves
    teacher = ViaPointTeacher(
        TeacherConfig(feedback_probability=1.0, delay_min=0.02, delay_max=0.05, seed=1)
    )
    learner.human_guidance = True
    plan = learner.plan(np.random.default_rng(0))
    result = execute_rollout(prim, task, plan, teacher=teacher, coach=coach)
    assert result.advised and result.updates
    w_steps = prim.layout.unflatten(result.params)
    changed = np.nonzero(np.any(np.diff(w_steps, axis=0) != 0, axis=(1, 2)))[0]
    assert changed.size >= 1
    # weights change at the first cycle the advice has arrived by, not before
    assert prim.times[changed[0]] + 1e-9 >= result.advice[0].t > prim.times[changed[0] - 1]
    np.testing.assert_allclose(w_steps[0], plan.weights)
    replay = prim.rollout_stepwise(w_steps)
    np.testing.assert_allclose(result.trajectory.x, replay.x)
    assert result.cost.total == pytest.approx(task.evaluate(replay).total)
    # the roll-out's end weights include advice that arrived after the movement
    total_delta = sum(u.delta_w for u in result.updates)
    np.testing.assert_allclose(result.final_weights, plan.weights + total_delta)


def rel_at(curves, n):
    return np.mean([c.at_rollout(n) for c in curves])


@pytest.mark.slow
def test_hybrid_with_a_perfect_teacher_learns_faster_than_ps_alone():
    task = ViaPointTask(n_dofs=2)
    perfect = LearnerSettings(teacher=TeacherConfig(feedback_probability=1.0))
    hybrid = [
        run_viapoint(task, method="hybrid", n_rollouts=60, seed=s, settings=perfect)
        for s in range(5)
    ]
    ps = [run_viapoint(task, method="ps", n_rollouts=60, seed=s) for s in range(5)]
    for n in (20, 30, 60):
        assert rel_at(hybrid, n) < 0.5 * rel_at(ps, n), n
    assert all(c.guided.mean() > 0.5 for c in hybrid)
    assert all(c.presses.sum() > 0 for c in hybrid)


@pytest.mark.slow
@pytest.mark.parametrize("updater", ["pi2", "pibb"])
def test_a_teacher_who_is_always_wrong_does_not_make_the_hybrid_diverge(updater):
    task = ViaPointTask(n_dofs=2)
    liar = LearnerSettings(
        updater=updater,
        teacher=TeacherConfig(feedback_probability=1.0, wrong_sign_probability=1.0),
    )
    for seed in range(2):
        hybrid = run_viapoint(task, method="hybrid", n_rollouts=100, seed=seed, settings=liar)
        alone = run_viapoint(task, method="coach", n_rollouts=100, seed=seed, settings=liar)
        assert hybrid.guided.mean() > 0.5  # the liar really did steer most roll-outs
        assert np.all(np.isfinite(hybrid.cost))
        # COACH alone follows the wrong advice far away; PS's update filters it out
        assert alone.relative.max() > 10.0
        assert hybrid.relative.max() < 1.5, hybrid.relative.max()


@pytest.mark.slow
def test_hybrid_works_with_the_episode_based_updater():
    task = ViaPointTask(n_dofs=2)
    settings = LearnerSettings(updater="pibb")
    hybrid = [
        run_viapoint(task, method="hybrid", n_rollouts=60, seed=s, settings=settings)
        for s in range(3)
    ]
    ps = [
        run_viapoint(task, method="ps", n_rollouts=60, seed=s, settings=settings) for s in range(3)
    ]
    assert rel_at(hybrid, 40) < rel_at(ps, 40)
