import numpy as np
import pytest

from coachd.errors import ParameterError, UnknownParameterError
from coachd.learning.coach import CoachConfig
from coachd.learning.dmp import DMP
from coachd.learning.promp import ProMP
from coachd.learning.trajectory import Demonstration, min_jerk
from coachd.validation import from_mapping


def wavy_demo(t, amp=0.3, phase=0.0):
    s = (t - t[0]) / (t[-1] - t[0])
    return np.stack(
        [s + amp * np.sin(2 * np.pi * s + phase), 0.5 * s**2 - amp * np.sin(np.pi * s)], 1
    )


@pytest.mark.parametrize("gating", ["sigmoid", "phase"])
def test_dmp_reaches_its_goal(gating):
    rng = np.random.default_rng(0)
    dmp = DMP([0.0, 1.0], [1.0, -0.5], duration=0.5, dt=0.002, gating=gating)
    dmp.weights = rng.normal(0, 50, dmp.layout.shape)
    stepper = dmp.stepper()
    for _ in range(dmp.n_samples):
        stepper.step(dmp.weights)
    for _ in range(400):  # hold after the end: the spring settles on the goal
        x = stepper.step(dmp.weights)
    np.testing.assert_allclose(x, dmp.goal, atol=1e-3)
    tr = dmp.rollout()
    np.testing.assert_allclose(tr.x[..., 0, :], dmp.start)


def test_dmp_reproduces_a_fitted_demonstration():
    t = np.linspace(0, 1.2, 300)
    demo = Demonstration(t, wavy_demo(t))
    dmp = DMP(np.zeros(2), np.ones(2), duration=1.0, dt=0.005, n_basis=30).fit(demo)
    ref = demo.resampled(dmp.n_samples)
    err = np.abs(dmp.rollout().x - ref)
    assert err.max() < 0.02, err.max()
    np.testing.assert_allclose(dmp.start, ref[0])
    np.testing.assert_allclose(dmp.goal, ref[-1])


def test_dmp_stepwise_equals_vectorised_with_changing_weights():
    dmp = DMP([0.0], [1.0], duration=0.5, dt=0.01)
    dmp.fit(Demonstration(dmp.times, min_jerk([0.0], [1.0], dmp.times)))
    rng = np.random.default_rng(3)
    w_steps = dmp.weights + np.cumsum(rng.normal(0, 5, (dmp.n_samples, 1, dmp.n_basis)), axis=0)
    stepper = dmp.stepper()
    xs = np.array([stepper.step(w_steps[i]).copy() for i in range(dmp.n_samples)])
    np.testing.assert_allclose(xs, dmp.rollout_stepwise(w_steps).x, atol=1e-12)
    # a batch of constant-weight roll-outs in one call
    batch = dmp.weights + rng.normal(0, 5, (7, 1, dmp.n_basis))
    tr = dmp.rollout(batch)
    assert tr.x.shape == (7, dmp.n_samples, 1)
    np.testing.assert_allclose(tr.x[3], dmp.rollout(batch[3]).x)


def test_dmp_velocity_and_acceleration_are_consistent():
    dmp = DMP([0.0], [1.0], duration=0.5, dt=0.001)
    dmp.weights = np.random.default_rng(4).normal(0, 80, dmp.layout.shape)
    tr = dmp.rollout()
    # the semi-implicit Euler identities: x' = x + dt·ẋ', ẋ' = ẋ + dt·ẍ
    np.testing.assert_allclose(np.diff(tr.x[:, 0]) / dmp.dt, tr.xd[1:, 0], atol=1e-9)
    np.testing.assert_allclose(np.diff(tr.xd[:, 0]) / dmp.dt, tr.xdd[:-1, 0], atol=1e-6)


def test_promp_regression_reproduces_demonstrations():
    t = np.linspace(0, 2.0, 150)
    demo = Demonstration(t, wavy_demo(t))
    promp = ProMP(("x", "y"), duration=2.0, dt=0.01, n_basis=25).fit(demo)
    err = np.abs(promp.rollout().x - demo.resampled(promp.n_samples))
    assert err.max() < 0.01, err.max()


def test_promp_fit_from_several_demonstrations_gives_mean_and_covariance():
    t = np.linspace(0, 1.0, 120)
    rng = np.random.default_rng(5)
    demos = [Demonstration(t, wavy_demo(t, amp=0.3 + rng.normal(0, 0.02))) for _ in range(5)]
    promp = ProMP(("x", "y"), duration=1.0, dt=0.01, n_basis=15).fit(demos)
    mean_demo = np.mean([d.resampled(promp.n_samples) for d in demos], axis=0)
    assert np.abs(promp.rollout().x - mean_demo).max() < 0.01
    cov = promp.covariance
    assert cov is not None and cov.shape == (30, 30)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_features_and_jacobian_shapes():
    promp = ProMP(("x", "y", "z"), duration=1.0, dt=0.01, n_basis=12)
    g = promp.features
    assert g.shape == (promp.n_samples, 12)
    np.testing.assert_allclose(g.sum(axis=1), 1.0)  # normalised basis
    # x_t = g_tᵀ w, so ∂x_t/∂w = g_t (eq. 5)
    w = np.random.default_rng(6).normal(size=promp.layout.shape)
    i, b = 40, 5
    dw = np.zeros_like(w)
    dw[1, b] = 1e-3
    delta = (promp.rollout(w + dw).x - promp.rollout(w).x)[i, 1] / 1e-3
    assert delta == pytest.approx(g[i, b])


def test_flat_parameter_vector_has_named_blocks():
    dmp = DMP(np.zeros(3), np.ones(3), duration=1.0, dt=0.01, n_basis=4, dims=("a", "b", "c"))
    flat = np.arange(12.0)
    dmp.set_flat(flat)
    np.testing.assert_array_equal(dmp.weights[1], [4, 5, 6, 7])
    np.testing.assert_array_equal(dmp.get_flat()[dmp.layout.block("c")], [8, 9, 10, 11])
    with pytest.raises(ParameterError, match="no parameter block 'd'"):
        dmp.layout.block("d")


def test_invalid_parameters_raise_clear_errors():
    dmp = DMP([0.0, 0.0], [1.0, 1.0], duration=0.5, dt=0.01)
    with pytest.raises(ParameterError, match=r"weights: expected shape \(2, 10\)"):
        dmp.weights = np.zeros((3, 10))
    with pytest.raises(ParameterError, match="NaN"):
        dmp.weights = np.full((2, 10), np.nan)
    with pytest.raises(ParameterError, match="flat parameters: expected length 20"):
        dmp.set_flat(np.zeros(19))
    with pytest.raises(ParameterError, match="goal: expected shape"):
        DMP([0.0, 0.0], [1.0], duration=0.5, dt=0.01)
    with pytest.raises(ParameterError, match="dt"):
        DMP([0.0], [1.0], duration=0.5, dt=1.0)
    with pytest.raises(ParameterError, match="gating"):
        DMP([0.0], [1.0], duration=0.5, dt=0.01, gating="linear")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="n_bases"):
        DMP([0.0], [1.0], duration=0.5, dt=0.01, n_bases=5)  # type: ignore[call-arg]
    with pytest.raises(UnknownParameterError, match=r"unknown option\(s\) \['betta'\]"):
        from_mapping(CoachConfig, {"beta": 0.4, "betta": 0.6}, where="profile.yaml: learner.coach")
    with pytest.raises(ParameterError, match="beta"):
        CoachConfig(beta=1.5)
    with pytest.raises(ParameterError, match="strictly increasing"):
        Demonstration(np.array([0.0, 0.0, 1.0]), np.zeros((3, 2)))
