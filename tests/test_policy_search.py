import numpy as np
import pytest

from coachd.errors import ParameterError
from coachd.learning.experiment import LearnerSettings, run_viapoint
from coachd.learning.policy_search import PI2, PIBB, NoiseSchedule, Sample, eliteness_weights
from coachd.learning.tasks.viapoint import ViaPointTask


@pytest.mark.parametrize("updater", ["pi2", "pibb"])
@pytest.mark.parametrize("n_dofs", [1, 2])
def test_policy_search_reduces_the_via_point_cost(updater, n_dofs):
    task = ViaPointTask(n_dofs=n_dofs)
    settings = LearnerSettings(updater=updater)
    for seed in range(3):
        curve = run_viapoint(task, method="ps", n_rollouts=150, seed=seed, settings=settings)
        assert curve.relative[-1] < 0.5, (seed, curve.relative[-1])
        assert np.all(np.isfinite(curve.cost))
        assert curve.presses.sum() == 0  # no teacher in plain Policy Search


def test_eliteness_weights():
    costs = np.array([[3.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    p = eliteness_weights(costs, 10.0)
    np.testing.assert_allclose(p.sum(axis=0), 1.0)
    assert p[1, 0] > p[2, 0] > p[0, 0]
    assert p[0, 0] == pytest.approx(np.exp(-10) / (1 + np.exp(-5) + np.exp(-10)))
    np.testing.assert_allclose(p[:, 1], 1 / 3)  # equal costs: equal weights


def _pi2(n_samples=11, n_basis=4):
    from coachd.learning.primitive import ParameterLayout

    layout = ParameterLayout(("a",), n_basis)
    feats = np.eye(n_basis)[np.linspace(0, n_basis - 1, n_samples).round().astype(int)]
    return PI2(layout, feats, np.zeros(n_basis), NoiseSchedule(1.0, anneal_updates=10)), feats


def test_pi2_moves_each_weight_toward_the_samples_cheap_where_it_was_active():
    pi2, feats = _pi2()
    n = feats.shape[0]
    # sample 0 explored +1 on basis 0 only and was cheap early; sample 1 explored −1, costly
    p0 = np.zeros((n, 4))
    p0[:, 0] = 1.0
    p1 = -p0
    c0 = np.zeros(n)
    c1 = np.ones(n)
    pi2.update([Sample(p0, c0), Sample(p1, c1)])
    assert pi2.mean[0] > 0.99
    np.testing.assert_allclose(pi2.mean[1:], 0.0, atol=1e-12)  # unexplored weights stay


def test_pi2_anneals_exploration_and_rejects_bad_samples():
    pi2, feats = _pi2()
    rng = np.random.default_rng(0)
    s0 = np.std([pi2.exploration(rng) for _ in range(2000)])
    n = feats.shape[0]
    for _ in range(5):
        pi2.update([Sample(np.zeros((n, 4)), np.ones(n)), Sample(np.zeros((n, 4)), np.ones(n))])
    s5 = np.std([pi2.exploration(rng) for _ in range(2000)])
    assert s5 == pytest.approx(0.5 * s0, rel=0.1)  # max(0.1, (10 − 5)/10)
    with pytest.raises(ParameterError, match="at least 2"):
        pi2.update([Sample(np.zeros((n, 4)), np.ones(n))])
    with pytest.raises(ParameterError, match="sample params"):
        pi2.update([Sample(np.zeros((n, 3)), np.ones(n))] * 2)
    with pytest.raises(ParameterError, match="NaN"):
        Sample(np.zeros((n, 4)), np.full(n, np.nan))


def test_pibb_adapts_its_covariance():
    from coachd.learning.primitive import ParameterLayout

    layout = ParameterLayout(("a",), 2)
    feats = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    pibb = PIBB(layout, feats, np.zeros(2), NoiseSchedule(1.0))
    rng = np.random.default_rng(1)
    for _ in range(30):  # cost depends on weight 0 only: spread along 1 stays, along 0 shrinks
        thetas = [pibb.exploration(rng) for _ in range(10)]
        samples = [
            Sample(np.tile(th, (3, 1)), np.array([0, 0, (th[0] - 2.0) ** 2])) for th in thetas
        ]
        pibb.update(samples)
    assert pibb.mean[0] == pytest.approx(2.0, abs=0.2)
    cov = pibb.covariance
    assert cov[0, 0] < 0.1 * cov[1, 1]


def _adapting_pi2(n_basis=4, adapt_from="explored"):
    from coachd.learning.primitive import ParameterLayout

    layout = ParameterLayout(("a", "b"), n_basis)
    feats = np.eye(n_basis)[np.linspace(0, n_basis - 1, 11).round().astype(int)]
    noise = NoiseSchedule(1.0, anneal_updates=10)
    return PI2(
        layout, feats, np.zeros(2 * n_basis), noise, adapt_exploration=True, adapt_from=adapt_from
    )


def _run(pi2, cost, updates, rng):
    n = pi2.features.shape[0]
    for _ in range(updates):
        thetas = [pi2.exploration(rng) for _ in range(10)]
        samples = [Sample(np.tile(t, (n, 1)), np.r_[np.zeros(n - 1), cost(t)]) for t in thetas]
        pi2.update(samples)


def test_pi2_exploration_adapts_narrowing_at_an_optimum_and_widening_where_larger_is_better():
    rng = np.random.default_rng(0)
    at_optimum = _adapting_pi2()  # the mean is the optimum: the best samples are the nearest
    _run(at_optimum, lambda t: float(t @ t), 8, rng)
    assert np.all(at_optimum.exploration_std() < 0.5)
    assert np.all(at_optimum.exploration_std() >= 0.1 - 1e-12)  # the floor holds
    uphill = _adapting_pi2()  # a still policy: the bigger "a"'s swing, the better
    _run(uphill, lambda t: -float(np.abs(t[:4]).sum()), 8, rng)
    std = uphill.exploration_std()
    assert std[0] > 1.5 and std[0] > 1.5 * std[1]  # wider along what pays, not everywhere
    # a checkpoint restores the adapted exploration exactly
    copy = _adapting_pi2()
    copy.load_state_arrays(uphill.state_arrays())
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    np.testing.assert_array_equal(uphill.exploration(a), copy.exploration(b))


def test_pi2_exploration_adapts_from_noise_explored_rollouts_only():
    pi2 = _adapting_pi2()
    n = pi2.features.shape[0]
    before = pi2.exploration_std().copy()
    guided = [Sample(np.full((n, 8), 5.0), np.r_[np.zeros(n - 1), -i], guided=True) for i in (1, 2)]
    plain = Sample(np.zeros((n, 8)), np.r_[np.zeros(n - 1), 0.0])
    pi2.update([*guided, plain])  # one PS roll-out: nothing to adapt from
    np.testing.assert_array_equal(pi2.exploration_std(), before)


def test_pi2_exploration_adapts_from_guided_rollouts_too_when_asked():
    """adapt_from="all" (ball-in-a-cup's hybrid): the guided samples, here the best ones
    and near the mean, narrow the exploration; by default they are left out."""
    n = _adapting_pi2().features.shape[0]
    guided = [Sample(np.full((n, 8), 0.1), np.r_[np.zeros(n - 1), -i], guided=True) for i in (1, 2)]
    plain = [Sample(np.full((n, 8), 2.0 * s), np.r_[np.zeros(n - 1), 1.0]) for s in (-1, 1)]
    default, everything = _adapting_pi2(), _adapting_pi2(adapt_from="all")
    for pi2 in (default, everything):
        pi2.update([*guided, *plain])
    assert np.all(everything.exploration_std() < 0.8)  # ½·1 + ½·(~0.1)² per weight
    assert np.all(default.exploration_std() > 1.2)  # from the two wide PS samples only
    with pytest.raises(ParameterError, match="adapt_from"):
        _adapting_pi2(adapt_from="guided")
