import numpy as np
import pytest

from coachd.drivers.base import FaultKind, JointState, Lifecycle, LifecycleError
from coachd.drivers.mujoco_sim import MujocoDriver, MujocoParams
from coachd.drivers.registry import open_driver
from coachd.errors import ParameterError
from coachd.robots import iiwa14, ur5


def test_lifecycle_follows_unconfigured_inactive_active():
    drv = open_driver("mujoco", robot="planar_3dof", period=0.002)
    assert drv.lifecycle is Lifecycle.UNCONFIGURED
    with pytest.raises(LifecycleError, match="cannot activate while unconfigured"):
        drv.activate()
    drv.configure()
    assert drv.lifecycle is Lifecycle.INACTIVE
    state = JointState.zeros(3)
    drv.read(state)  # inactive = talking, reading
    drv.activate()
    assert drv.lifecycle is Lifecycle.ACTIVE
    with pytest.raises(LifecycleError):
        drv.configure()
    drv.deactivate()
    assert drv.lifecycle is Lifecycle.INACTIVE
    drv.shutdown()
    assert drv.lifecycle is Lifecycle.UNCONFIGURED


def test_unknown_driver_is_named():
    with pytest.raises(ParameterError, match=r"unknown driver 'fri'.*mujoco"):
        open_driver("fri")


@pytest.mark.parametrize("robot", ["planar_3dof", "planar_50dof", "ur5", "iiwa14"])
def test_position_servo_reaches_a_target(robot):
    drv = open_driver("mujoco", robot=robot, period=0.002)
    drv.configure()
    drv.activate()
    target = np.full(drv.n_joints, 0.3)
    for _ in range(1500):
        drv.write(target)
    state = JointState.zeros(drv.n_joints)
    drv.read(state)
    np.testing.assert_allclose(state.q, target, atol=1e-4)  # gravity is compensated
    assert not drv.health.faulted
    assert state.t == pytest.approx(3.0)  # lock-step: 1500 periods of 2 ms


@pytest.mark.parametrize("model", [ur5(), iiwa14()], ids=lambda m: m.name)
def test_pinocchio_and_mujoco_agree_on_body_poses(model):
    drv = MujocoDriver(model, 0.002)
    kin = model.kinematics()
    pm, pd = kin.model, kin.data
    import mujoco
    import pinocchio as pin

    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(kin.lower * 0.8, kin.upper * 0.8)
        drv.data.qpos[:] = q
        mujoco.mj_kinematics(drv.model, drv.data)
        pin.framesForwardKinematics(pm, pd, q)
        for i in range(1, drv.model.nbody):
            name = drv.model.body(i).name
            if not pm.existFrame(name):
                continue
            fid = pm.getFrameId(name)
            np.testing.assert_allclose(drv.data.xpos[i], pd.oMf[fid].translation, atol=1e-9)
            np.testing.assert_allclose(
                drv.data.xmat[i].reshape(3, 3), pd.oMf[fid].rotation, atol=1e-9
            )
        np.testing.assert_allclose(drv.body_position(model.frame), kin.fk(q), atol=1e-9)


def test_an_unstable_simulation_is_a_typed_fault_that_deactivates():
    drv = MujocoDriver("planar_3dof", 0.01)
    drv.configure()
    drv.activate()
    drv.data.qvel[:] = 1e12  # a blow-up: MuJoCo detects it and resets the state
    drv.write(np.zeros(3))
    assert drv.health.faulted
    assert drv.health.faults[0].kind is FaultKind.SIMULATION_UNSTABLE
    assert drv.lifecycle is Lifecycle.INACTIVE
    with pytest.raises(LifecycleError, match="faults"):
        drv.activate()


def test_bad_driver_parameters():
    with pytest.raises(ParameterError, match="kp"):
        MujocoParams(kp=-1)
    with pytest.raises(ParameterError, match="initial_q"):
        MujocoDriver("planar_3dof", 0.002, initial_q=[0.0, 0.0])
