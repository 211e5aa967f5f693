import numpy as np
import pytest

from coachd.learning.experiment import LearnerSettings, make_updater, run_viapoint, viapoint_coach
from coachd.learning.hybrid import HybridConfig, HybridLearner, RolloutMode
from coachd.learning.people import Population, ViaPointPerson, slow_person
from coachd.learning.policy_search import Sample
from coachd.learning.reaction import DelayWindowEstimator, RolloutRecord
from coachd.learning.rollout import execute_rollout
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import TeacherConfig, ViaPointTeacher


def learner_for(task, settings=None):
    settings = settings or LearnerSettings()
    prim = task.initial_primitive()
    learner = HybridLearner(prim.layout, make_updater(prim, settings), HybridConfig(10, 5, True))
    return prim, learner


def test_human_guidance_follows_whether_advice_was_used():
    task = ViaPointTask(n_dofs=2)
    prim, learner = learner_for(task)
    rng = np.random.default_rng(0)
    n, p = prim.n_samples, prim.layout.size
    plain = Sample(np.tile(prim.get_flat(), (n, 1)), np.ones(n))
    assert learner.plan(rng).mode == RolloutMode.POLICY_SEARCH  # off by default
    learner.finish(plain, advice_used=True)  # a creditable press during a PS roll-out
    plan = learner.plan(rng)
    assert plan.mode == RolloutMode.COACH
    np.testing.assert_allclose(plan.weights, learner.mean_weights)  # w_1 = w^[k]
    corrected_final = prim.weights + 1.0
    learner.finish(
        Sample(np.zeros((n, p)), np.ones(n), guided=True),
        advice_used=True,
        final_weights=corrected_final,
    )
    plan = learner.plan(rng)
    assert plan.mode == RolloutMode.COACH
    np.testing.assert_allclose(plan.weights, corrected_final)  # [w_{m+1}]_1 = [w_m]_T
    learner.finish(Sample(np.zeros((n, p)), np.ones(n), guided=True), advice_used=False)
    assert learner.plan(rng).mode == RolloutMode.POLICY_SEARCH  # nothing applied → off next time


def quadratic_learner(prim, target):
    """A learner whose task model is the distance to ``target`` weights (the judge under test)."""
    cost = lambda w: float(np.sum((np.asarray(w) - target) ** 2)) + 1.0  # noqa: E731
    return HybridLearner(
        prim.layout, make_updater(prim, LearnerSettings()), HybridConfig(10, 5), cost
    )


def test_corrections_that_worsen_the_policy_suspend_guidance_for_growing_spans():
    task = ViaPointTask(n_dofs=2)
    prim = task.initial_primitive()
    better = prim.weights + 0.1  # the model's optimum: the mean (initial weights) is off it
    learner = quadratic_learner(prim, better)
    rng = np.random.default_rng(0)
    n = prim.n_samples
    start = prim.get_flat()
    worse = prim.weights - 0.5
    spans = []
    for _ in range(4):
        learner.human_guidance = True
        while learner.plan(rng).mode is not RolloutMode.COACH:
            learner.finish(Sample(np.tile(start, (n, 1)), np.ones(n)), advice_used=True)
        before = learner.n_updates
        learner.finish(
            Sample(np.tile(start, (n, 1)), np.ones(n), guided=True),
            advice_used=True,
            final_weights=worse,
        )
        assert learner.plan(rng).mode is RolloutMode.POLICY_SEARCH  # not carried, suspended
        spans.append(learner.suspended_until - before)
    assert spans == [1, 2, 4, 8]
    # corrections that help: carried into the next roll-out, the suspension is lifted
    while learner.guidance_suspended:
        learner.finish(Sample(np.tile(start, (n, 1)), np.ones(n)), advice_used=False)
    learner.human_guidance = True
    assert learner.plan(rng).mode is RolloutMode.COACH
    good = learner.mean_weights + 0.9 * (better - learner.mean_weights)
    learner.finish(  # started far off, corrected past the mean towards the optimum: it helped
        Sample(np.tile(prim.layout.flatten(worse), (n, 1)), np.ones(n), guided=True),
        advice_used=True,
        final_weights=good,
    )
    assert (learner.failed_guidance, learner.guidance_suspended) == (0, False)
    plan = learner.plan(rng)
    assert plan.mode is RolloutMode.COACH  # and its end weights are carried
    np.testing.assert_allclose(plan.weights, good)


def test_a_press_in_a_ps_rollout_corrects_the_weights_that_rollout_ran():
    """Alg. 4 keeps the PS movement pure; the correction starts the next, guided roll-out.

    (Before, guidance switched on and the guided roll-out re-ran the unchanged mean,
    which the person had not judged: half the guided roll-outs applied nothing.)
    """
    task = ViaPointTask(n_dofs=2)
    prim = task.initial_primitive()
    cost = lambda w: float(task.evaluate(prim.rollout(w)).total)  # noqa: E731
    learner = HybridLearner(
        prim.layout, make_updater(prim, LearnerSettings()), HybridConfig(10, 5), cost
    )
    coach = viapoint_coach(task, prim, LearnerSettings().coach)
    teacher = ViaPointTeacher(
        TeacherConfig(feedback_probability=1.0, delay_min=0.02, delay_max=0.05, seed=1)
    )
    rng = np.random.default_rng(0)
    plan = learner.plan(rng)
    assert plan.mode is RolloutMode.POLICY_SEARCH
    result = execute_rollout(prim, task, plan, teacher=teacher, coach=coach)
    assert result.updates and result.advice_used
    # the movement is the noisy policy throughout; the corrections are in [w_m]_T only
    np.testing.assert_array_equal(
        result.params, np.tile(prim.layout.flatten(plan.weights), (prim.n_samples, 1))
    )
    np.testing.assert_allclose(result.trajectory.x, prim.rollout(plan.weights).x)
    total = sum(u.delta_w for u in result.updates)
    np.testing.assert_allclose(result.final_weights, plan.weights + total)
    assert cost(result.final_weights) < min(cost(plan.weights), cost(learner.mean_weights))
    mean = learner.mean_weights
    learner.finish(result.sample(), advice_used=True, final_weights=result.final_weights)
    guided = learner.plan(rng)
    assert guided.mode is RolloutMode.COACH
    # the corrections start it, from the roll-out's weights or from w^[k], whichever is better
    candidates = (result.final_weights, mean + total)
    best = min(candidates, key=cost)
    np.testing.assert_allclose(guided.weights, best)
    assert not np.allclose(guided.weights, mean)  # never the unchanged mean


def test_a_ps_rollouts_correction_is_carried_without_its_noise_when_that_is_better():
    """The guided roll-out must not repeat its parent's PS noise where the noise does harm.

    (Carried with it, the guided sample was the best of its batch, PI² moved w^[k] onto its
    noise, and under a wrong teacher the hybrid ended costlier than PS alone.)
    """
    task = ViaPointTask(n_dofs=2)
    prim = task.initial_primitive()
    target = prim.weights + 0.1
    n = prim.n_samples
    mean = prim.weights
    correction = 0.5 * (target - mean)  # half-way to the model's optimum
    rng = np.random.default_rng(0)
    harmful_noise = 0.3 * rng.standard_normal(prim.layout.shape)
    useful_noise = 0.6 * (target - mean)  # noise along the correction: keep it
    for noise, carried in ((harmful_noise, mean + correction), (useful_noise, None)):
        learner = quadratic_learner(prim, target)
        noisy = prim.layout.flatten(mean + noise)
        learner.finish(
            Sample(np.tile(noisy, (n, 1)), np.ones(n)),
            advice_used=True,
            final_weights=mean + noise + correction,
        )
        plan = learner.plan(rng)
        assert plan.mode is RolloutMode.COACH
        expected = mean + noise + correction if carried is None else carried
        np.testing.assert_allclose(plan.weights, expected)


def test_a_correction_that_changes_nothing_turns_guidance_off_without_a_penalty():
    """A press credited where the policy has no effect (past the end) is not worth a roll-out."""
    task = ViaPointTask(n_dofs=2)
    prim = task.initial_primitive()
    better = prim.weights + 0.1
    learner = quadratic_learner(prim, better)
    n = prim.n_samples
    start = prim.get_flat()
    ghost = prim.weights + 1e-4 * (better - prim.weights)  # better, but by far less than 1 %
    learner.finish(
        Sample(np.tile(start, (n, 1)), np.ones(n)), advice_used=True, final_weights=ghost
    )
    assert learner.plan(np.random.default_rng(0)).mode is RolloutMode.POLICY_SEARCH
    assert (learner.failed_guidance, learner.guidance_suspended) == (0, False)


def line_learner(prim, cost_of_lambda, config):
    """A task model that is a function of λ: w(λ) = target + λ·(w0 − target), the mean at λ = 1."""
    target = prim.weights + 0.1
    f_mean = float(np.sum((prim.weights - target) ** 2))

    def cost(w):
        return cost_of_lambda(np.sqrt(float(np.sum((np.asarray(w) - target) ** 2)) / f_mean))

    def at(lam):
        return target + lam * (prim.weights - target)

    return HybridLearner(prim.layout, make_updater(prim, LearnerSettings()), config, cost), at


def test_one_percent_better_of_a_negative_cost_is_lower_not_higher():
    """A correction from a noisy start that ends worse than w^[k] is not "better" (signed cost)."""
    prim = ViaPointTask(n_dofs=2).initial_primitive()
    config = HybridConfig(10, 5, carry_from="rollout")  # judged as the person saw it
    learner, at = line_learner(prim, lambda lam: 0.5 * lam**2 - 1.0, config)
    n = prim.n_samples
    start, end = at(np.sqrt(1.4)), at(np.sqrt(1.008))  # costs −0.30 → −0.496; w^[k]: −0.5
    assert learner.policy_cost(end) > learner.policy_cost(learner.mean_weights)
    flat = np.tile(prim.layout.flatten(start), (n, 1))
    learner.finish(Sample(flat, np.full(n, -0.3 / n)), advice_used=True, final_weights=end)
    assert learner.plan(np.random.default_rng(0)).mode is RolloutMode.POLICY_SEARCH


@pytest.mark.parametrize("reference", ["relative", "exploration"])
def test_a_small_real_gain_earns_guidance_when_it_beats_what_ps_gains(reference):
    """Near a flat start (ball-in-a-cup from scratch) PS gains 0.02 %, a correction 0.2 %."""
    prim = ViaPointTask(n_dofs=2).initial_primitive()
    config = HybridConfig(10, 5, gain_reference=reference)
    learner, at = line_learner(prim, lambda lam: 1.0 - 0.01 * (1.0 - lam**2), config)
    n = prim.n_samples
    for lam in (1.001, np.sqrt(0.98)):  # PS roll-outs: one a bit worse, one 0.02 % better
        flat = np.tile(prim.layout.flatten(at(lam)), (n, 1))
        cost = learner.policy_cost(at(lam))
        learner.finish(Sample(flat, np.full(n, cost / n)), advice_used=False)
    start = at(np.sqrt(0.99))  # PS noise, then a press: 0.01 % → 0.2 % better than w^[k]
    end = at(np.sqrt(0.8))
    flat = np.tile(prim.layout.flatten(start), (n, 1))
    cost = learner.policy_cost(start)
    learner.finish(Sample(flat, np.full(n, cost / n)), advice_used=True, final_weights=end)
    plan = learner.plan(np.random.default_rng(0))
    if reference == "relative":  # 0.2 % is below 1 % of the cost: left to PS
        assert plan.mode is RolloutMode.POLICY_SEARCH
    else:
        assert plan.mode is RolloutMode.COACH
        np.testing.assert_allclose(plan.weights, end)
    assert (learner.failed_guidance, learner.guidance_suspended) == (0, False)


def test_noise_anneals_by_policy_search_rollouts_only():
    task = ViaPointTask(n_dofs=2)
    prim, learner = learner_for(task)
    n = prim.n_samples
    std0 = learner.updater.exploration_std().copy()
    flat = np.tile(prim.get_flat(), (n, 1))
    for i in range(10):  # a first batch made only of guided roll-outs
        learner.finish(Sample(flat, np.full(n, float(i)), guided=True), advice_used=True)
    assert learner.n_updates == 1
    np.testing.assert_allclose(learner.updater.exploration_std(), std0)
    for i in range(5):  # then one of PS roll-outs
        learner.finish(Sample(flat, np.full(n, float(i))), advice_used=False)
    assert learner.n_updates == 2
    assert np.all(learner.updater.exploration_std() < std0)


@pytest.mark.slow
def test_a_teacher_slower_than_the_credit_window_leaves_policy_search_alone():
    """Every press arrives too late to be credited: the hybrid is PS, roll-out for roll-out.

    (The paper's rule turned guidance on for any press: 93 % of roll-outs then re-ran the
    unchanged mean and PS starved.)
    """
    task = ViaPointTask(n_dofs=2)
    slow = LearnerSettings(
        teacher=TeacherConfig(feedback_probability=1.0, delay_min=0.8, delay_max=1.2),
        delay_window="fixed",  # the window stays 0.10-0.28 s (no online estimate)
    )
    hybrid = run_viapoint(task, method="hybrid", n_rollouts=40, seed=3, settings=slow)
    ps = run_viapoint(task, method="ps", n_rollouts=40, seed=3)
    assert hybrid.presses.sum() > 0
    assert not hybrid.guided.any()
    np.testing.assert_array_equal(hybrid.cost, ps.cost)


def test_ps_mode_never_follows_advice_and_updates_after_k_then_k_minus_reuse():
    task = ViaPointTask(n_dofs=2)
    prim, learner = learner_for(task)
    n = prim.n_samples
    updates = [
        learner.finish(
            Sample(np.tile(prim.get_flat(), (n, 1)), np.full(n, float(i))), advice_used=False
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
    assert all(c.guided[:20].mean() > 0.3 for c in hybrid)
    assert all(c.presses.sum() > 0 for c in hybrid)


@pytest.mark.slow
@pytest.mark.parametrize("updater", ["pi2", "pibb"])
def test_a_teacher_who_is_always_wrong_is_soon_left_to_policy_search(updater):
    task = ViaPointTask(n_dofs=2)
    liar = LearnerSettings(
        updater=updater,
        teacher=TeacherConfig(feedback_probability=1.0, wrong_sign_probability=1.0),
    )
    for seed in range(2):
        hybrid = run_viapoint(task, method="hybrid", n_rollouts=100, seed=seed, settings=liar)
        alone = run_viapoint(task, method="coach", n_rollouts=100, seed=seed, settings=liar)
        ps = run_viapoint(task, method="ps", n_rollouts=100, seed=seed, settings=liar)
        assert hybrid.presses.sum() > 0 and hybrid.corrected.any()  # the liar was credited
        # ... but its corrections are judged before a roll-out is spent on them
        assert hybrid.guided.mean() < 0.05
        # COACH alone follows the wrong advice far away; the hybrid stays with PS
        assert alone.relative.max() > 10.0
        assert hybrid.relative.max() < 1.5, hybrid.relative.max()
        assert hybrid.relative[-1] < 1.5 * ps.relative[-1] + 0.01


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


@pytest.mark.slow
def test_the_credit_window_of_a_slow_person_is_found_online():
    """A person reacting in U(0.5, 1.0) s: the learner moves its window off 0.10-0.28 s."""
    task = ViaPointTask(n_dofs=2)
    person = slow_person(Population().draw(np.random.default_rng(20_000)), (0.5, 1.0))
    curve = run_viapoint(
        task,
        method="hybrid",
        n_rollouts=40,
        seed=0,
        settings=LearnerSettings(delay_window="online"),
        teacher=ViaPointPerson(person, seed=1),
    )
    assert curve.windows[0][1:] == (0.10, 0.28)
    start, lo, hi = curve.windows[-1]
    assert start > 0 and lo >= 0.3 and hi >= 0.8, curve.windows
    fixed = run_viapoint(
        task,
        method="hybrid",
        n_rollouts=40,
        seed=0,
        settings=LearnerSettings(delay_window="fixed"),
        teacher=ViaPointPerson(person, seed=1),
    )
    assert fixed.windows == ((0, 0.10, 0.28),)


def test_the_window_estimator_replays_a_bounded_number_of_presses():
    task = ViaPointTask(n_dofs=2)
    prim = task.initial_primitive()
    settings = LearnerSettings()
    est = DelayWindowEstimator(
        lambda cfg: viapoint_coach(task, prim, cfg),
        lambda w: float(task.evaluate(prim.rollout(w)).total),
        settings.coach,
    )
    traj = prim.rollout(prim.weights)
    flood = [(0.3 + 1e-4 * i, np.array([1.0, 0.0])) for i in range(5000)]
    record = RolloutRecord(prim.times, prim.features, traj.x, flood, prim.weights)
    est.observe(record)
    est.observe(record)
    est.observe(record)
    assert est.presses == 64  # at most 64 per roll-out, then settled (>= 60 presses)
