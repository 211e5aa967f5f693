import numpy as np
import pytest

from coachd.errors import ParameterError
from coachd.learning.coach import (
    CartesianUpdate,
    Coach,
    CoachConfig,
    CreditAssigner,
    JointSpaceUpdate,
)
from coachd.learning.promp import ProMP
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.trajectory import Demonstration
from coachd.robots import planar_arm_3dof, ur5


def line_promp():
    promp = ProMP(("x", "y"), duration=1.0, dt=0.01, n_basis=20)
    t = promp.times
    promp.fit(Demonstration(t, np.stack([t, 0.5 * t], axis=1)))
    return promp


def coach_for(promp, update, **cfg):
    return Coach(2, promp.n_basis, promp.n_dims, promp.dt, update, CoachConfig(**cfg))


def run_until(coach, promp, t_stop, outputs=None):
    x = promp.rollout().x if outputs is None else outputs
    for i, t in enumerate(promp.times):
        if t > t_stop + 1e-9:
            break
        coach.record(t, promp.features[i], x[i])


def test_one_advice_moves_the_trajectory_locally_in_the_advised_direction():
    promp = line_promp()
    coach = coach_for(promp, CartesianUpdate(promp.weight_scale), error_magnitude=0.1)
    run_until(coach, promp, 0.5)
    before = promp.rollout().x
    outcome = coach.advise(0.5, [1, 0])
    assert outcome is not None and outcome.credited_samples == 19  # ages 0.10 … 0.28 s at 100 Hz
    after = promp.rollout(promp.weights + outcome.delta_w).x
    change = after - before
    credited = (promp.times >= 0.22) & (promp.times <= 0.40)
    assert np.all(change[credited, 0] > 0)  # x increased where the advice was credited
    assert change[:, 1] == pytest.approx(np.zeros(promp.n_samples), abs=1e-12)  # y untouched
    peak = change[:, 0].max()
    far = (promp.times < 0.05) | (promp.times > 0.75)
    assert np.abs(change[far, 0]).max() < 0.05 * peak  # distant times nearly unchanged
    assert 0.3 < promp.times[np.argmax(change[:, 0])] < 0.33


def test_same_sign_advice_grows_h_model_and_the_step_alternating_advice_shrinks_it():
    promp = line_promp()
    coach = coach_for(promp, CartesianUpdate(promp.weight_scale))
    run_until(coach, promp, 0.5)
    outcomes = [coach.advise(0.5, [1, 0]) for _ in range(25)]
    H = np.array([o.H[0] for o in outcomes])
    steps = np.array([np.abs(o.delta_w[0]).sum() for o in outcomes])
    assert np.all(np.diff(H) > 0) and 0.9 < H[-1] <= 1.0
    assert np.all(np.diff(steps) > 0)
    assert outcomes[-1].alpha[0] == pytest.approx(min(H[-1] + 0.05, 1.0))
    assert outcomes[0].alpha[0] < 0.2  # the first correction is a small one
    alternating = [coach.advise(0.5, [(-1) ** k, 0]) for k in range(1, 16)]
    H_alt = np.abs([o.H[0] for o in alternating])
    assert H_alt[-1] < 0.2 * H[-1]
    assert np.abs(alternating[-1].delta_w).sum() < 0.3 * steps[-1]


def test_advice_outside_the_credit_window_changes_nothing():
    promp = line_promp()
    coach = coach_for(promp, CartesianUpdate(promp.weight_scale))
    run_until(coach, promp, 0.3)
    assert coach.advise(0.9, [1, 1]) is None  # every recorded sample is older than 0.28 s
    assert coach.advise(0.35, [0, 0]) is None
    with pytest.raises(ParameterError, match="only -1, 0"):
        coach.advise(0.35, [2, 0])
    with pytest.raises(ParameterError, match="advice h: expected shape"):
        coach.advise(0.35, [1, 0, 0])


def test_credit_assigner_weights_the_delay_window_uniformly():
    ca = CreditAssigner(n_basis=3, n_out=1, dt=0.01, delay_min=0.1, delay_max=0.2)
    for i in range(100):
        t = i * 0.01
        ca.record(t, np.array([t, 1.0, 0.0]), np.array([2 * t]))
    credit = ca.credit(0.99)
    assert credit is not None and credit.n_samples == 11  # ages 0.10 … 0.20
    assert credit.phi[1] == pytest.approx(1.0)
    assert credit.phi[0] == pytest.approx(0.99 - 0.15)  # mean time of the credited samples
    assert credit.output[0] == pytest.approx(2 * (0.99 - 0.15))


def joint_promp(q0, duration=1.0):
    dims = tuple(f"q{i}" for i in range(len(q0)))
    promp = ProMP(dims, duration=duration, dt=0.01, n_basis=15)
    t = promp.times
    return promp.fit(Demonstration(t, np.tile(q0, (len(t), 1)) + 0.05 * t[:, None]))


@pytest.mark.parametrize(
    ("model", "q0", "h", "axis"),
    [
        (planar_arm_3dof(), np.array([0.4, 0.8, 0.6]), [1, 0], 0),
        (planar_arm_3dof(), np.array([0.4, 0.8, 0.6]), [0, -1], 1),
        (ur5(), np.array([0.3, -1.2, 1.5, -1.8, -1.57, 0.0]), [0, 0, 1], 2),
        (ur5(), np.array([0.3, -1.2, 1.5, -1.8, -1.57, 0.0]), [-1, 0, 0], 0),
    ],
    ids=["3dof+x", "3dof-y", "ur5+z", "ur5-x"],
)
def test_alg3_moves_the_end_effector_in_the_advised_direction(model, q0, h, axis):
    kin = model.kinematics()
    promp = joint_promp(q0)
    coach = Coach(
        kin.n_task,
        promp.n_basis,
        promp.n_dims,
        promp.dt,
        JointSpaceUpdate(kin, promp.weight_scale),
        CoachConfig(error_magnitude=0.05),
    )
    run_until(coach, promp, 0.5)
    before = promp.rollout().x
    outcome = coach.advise(0.5, h)
    after = promp.rollout(promp.weights + outcome.delta_w).x
    i = int(np.argmin(np.abs(promp.times - 0.31)))
    moved = kin.fk(after[i]).copy() - kin.fk(before[i]).copy()
    sign = np.sign(np.sum(h))
    # x_t = g_tᵀw: the move is error_X scaled by Φ^cred·g_t (≈ 0.35 with this basis)
    assert sign * moved[axis] > 0.25 * np.abs(outcome.error_x[axis])
    others = np.delete(moved, axis)
    assert np.all(np.abs(others) < 0.5 * np.abs(moved[axis]))


def test_alg3_on_the_10dof_via_point_dmp():
    task = ViaPointTask(n_dofs=10)
    dmp = task.initial_primitive()
    kin = task.kinematics()
    coach = Coach(
        2,
        dmp.n_basis,
        dmp.n_dims,
        dmp.dt,
        JointSpaceUpdate(kin, dmp.weight_scale),
        CoachConfig(error_magnitude=0.1),
    )
    q = dmp.rollout().x
    run_until(coach, dmp, 0.4, outputs=q)
    outcome = coach.advise(0.4, [1, -1])
    tip_before = task.task_positions(q)
    tip_after = task.task_positions(dmp.rollout(dmp.weights + outcome.delta_w).x)
    # over the credited stretch (plus the DMP's lag) the tip moved the advised way;
    # the arm curls while it moves, so the joint change maps to slightly different
    # task directions along the way (the correspondence problem of §4.1)
    window = (dmp.times >= 0.15) & (dmp.times <= 0.35)
    delta = (tip_after - tip_before)[window].mean(axis=0)
    assert delta[0] > 0.1 * outcome.error_x[0] > 0
    assert delta[1] < 0.1 * outcome.error_x[1] < 0
    # the start is untouched and the movement still ends at the goal
    np.testing.assert_allclose(tip_after[0], tip_before[0], atol=1e-12)
    assert np.linalg.norm(tip_after[-1] - tip_before[-1]) < 0.2 * np.linalg.norm(delta)


def test_credit_at_press_moves_the_pen_where_it_is_as_well_as_where_the_person_looked():
    """c₀ > 0 (Alg. 2 line 14's weight of g_t): a share of the correction lands ahead of the pen."""
    promp = line_promp()
    before = promp.rollout().x
    changes = {}
    for c0 in (0.0, 1.0):
        coach = coach_for(
            promp, CartesianUpdate(promp.weight_scale), error_magnitude=0.1, credit_at_press=c0
        )
        run_until(coach, promp, 0.5)
        outcome = coach.advise(0.495, [1, 0])  # stamped between two samples, as a press is
        assert outcome is not None and outcome.credited_samples == 18  # ages 0.105 … 0.275 s
        changes[c0] = promp.rollout(promp.weights + outcome.delta_w).x[:, 0] - before[:, 0]
    ahead = promp.times > 0.5
    window_only, with_press = np.abs(changes[0.0]), np.abs(changes[1.0])
    assert window_only[ahead].sum() < 0.05 * window_only.sum()  # behind the pen
    assert with_press[ahead].sum() > 0.2 * with_press.sum()  # now also at and ahead of it
    assert np.all(changes[1.0][(promp.times > 0.45) & (promp.times < 0.55)] > 0)
    # after the movement has ended there is no pen left to move: the window alone
    coach = coach_for(promp, CartesianUpdate(promp.weight_scale), credit_at_press=1.0)
    run_until(coach, promp, 1.0)
    late = coach.advise(1.2, [1, 0])
    plain = coach_for(promp, CartesianUpdate(promp.weight_scale))
    run_until(plain, promp, 1.0)
    assert late is not None
    np.testing.assert_array_equal(late.delta_w, plain.advise(1.2, [1, 0]).delta_w)
    with pytest.raises(ParameterError, match="credit_at_press"):
        CoachConfig(credit_at_press=-1.0)
