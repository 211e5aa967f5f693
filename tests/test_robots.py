import numpy as np
import pytest

from coachd.errors import KinematicsError, ParameterError
from coachd.learning.tasks.viapoint import planar_fk
from coachd.robots import planar_arm, planar_arm_3dof, ur5


@pytest.mark.parametrize("n", [1, 2, 3, 10, 50, 64])
def test_planar_arm_fk_matches_closed_form(n):
    kin = planar_arm(n).kinematics()
    assert kin.n_joints == n
    rng = np.random.default_rng(n)
    for _ in range(5):
        q = rng.uniform(-1, 1, n)
        np.testing.assert_allclose(kin.fk(q), planar_fk(q, np.full(n, 1.0 / n)), atol=1e-12)
    np.testing.assert_allclose(kin.fk(np.zeros(n)), [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("model", [planar_arm(3), planar_arm(10), ur5()], ids=lambda m: m.name)
def test_jacobian_matches_finite_differences(model):
    kin = model.kinematics()
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.8, 0.8, kin.n_joints)
    jac = kin.jacobian(q).copy()
    eps = 1e-6
    fd = np.empty_like(jac)
    for j in range(kin.n_joints):
        dq = np.zeros(kin.n_joints)
        dq[j] = eps
        fd[:, j] = (kin.fk(q + dq).copy() - kin.fk(q - dq).copy()) / (2 * eps)
    np.testing.assert_allclose(jac, fd, atol=1e-6)


@pytest.mark.parametrize("model", [planar_arm_3dof(), planar_arm(10), ur5()], ids=lambda m: m.name)
def test_ik_reaches_nearby_target_from_seed(model):
    kin = model.kinematics()
    rng = np.random.default_rng(2)
    q0 = rng.uniform(-0.6, 0.6, kin.n_joints) + (
        np.array([0, -1.2, 1.5, -1.8, -1.6, 0]) if model.name == "ur5" else 0.3
    )
    x0 = kin.fk(q0).copy()
    target = x0 + rng.normal(0, 0.03, kin.n_task)
    result = kin.ik(target, q0)
    assert result.converged, result
    np.testing.assert_allclose(kin.fk(result.q), target, atol=1e-5)
    assert kin.within_limits(result.q)
    # seeded from the current joints it stays near them (same IK branch)
    assert np.max(np.abs(result.q - q0)) < 0.5


def test_ik_unreachable_target_reports_not_converged():
    kin = planar_arm(2).kinematics()
    result = kin.ik([3.0, 0.0], [0.1, 0.1])
    assert not result.converged
    assert result.error > 1.9


def test_joint_limits_come_from_the_description():
    kin = ur5().kinematics()
    assert kin.lower[2] == pytest.approx(-np.pi)
    assert kin.upper[0] == pytest.approx(2 * np.pi)
    clamped = kin.clamp(np.full(6, 10.0))
    assert np.all(clamped <= kin.upper)


def test_ur5_is_loaded_from_the_installed_package():
    model = ur5()
    assert model.urdf_path is not None and model.urdf_path.is_file()
    assert "example-robot-data" in str(model.urdf_path)


def test_bad_inputs_raise_named_errors():
    with pytest.raises(KinematicsError, match="n_dofs"):
        planar_arm(0)
    kin = planar_arm(3).kinematics()
    with pytest.raises(ParameterError, match="q: expected shape"):
        kin.fk(np.zeros(4))
    with pytest.raises(ParameterError, match="NaN"):
        kin.fk([0.0, np.nan, 0.0])
    from coachd.robots.kinematics import Kinematics

    with pytest.raises(KinematicsError, match="no frame"):
        Kinematics(kin.model, "nope")
