"""The learner against forged acks, lost roll-out records and a restarting daemon.

A real LearnerService on a real Zenoh session; the test plays the daemon with
sessions of its own and hands the service messages as its mailbox would.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from coachd.bus import messages as m
from coachd.bus.session import BusConfig, open_bus, wait_for
from coachd.launch.processes import free_port
from coachd.learner.service import LearnerService
from coachd.learner.setup import learning_setup

pytestmark = pytest.mark.timeout(120)
SETUP = learning_setup("sim")


@pytest.fixture
def learner():
    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}")
    daemon = open_bus(cfg, "daemon", SETUP.dims)
    with open_bus(cfg, "learner", SETUP.dims) as bus:
        service = LearnerService(SETUP, bus, method="hybrid", rollout_margin=0.5)
        assert wait_for(lambda: service._daemons.poll() or service._daemons.alive, 5.0)
        service.start()
        try:
            yield service, cfg, daemon
        finally:
            daemon.close()


def _state(service: LearnerService, version: int, *, executing: bool = True) -> m.State:
    n, k = SETUP.dims.n_joints, SETUP.dims.n_task
    return m.State(
        phase="executing" if executing else "armed",
        rollout=0,
        executing=executing,
        rollout_time=0.1,
        sample=10,
        robot_time=1.0,
        version=version,
        q=np.zeros(n),
        q_target=np.zeros(n),
        q_command=np.zeros(n),
        x_task=np.zeros(k),
        lateness_us=0.0,
        missed=0,
        fault="",
        learner_alive=True,
        stamp=time.time(),
    )


def _record(service: LearnerService, versions: list[int]) -> m.Rollout:
    p = service.primitive
    n = p.n_samples
    path = p.rollout(service.plan.weights).x
    q = path  # the sim profile learns in joint space
    version = np.array([versions[min(i * len(versions) // n, len(versions) - 1)] for i in range(n)])
    return m.Rollout(
        index=0,
        completed=True,
        period=float(p.times[1] - p.times[0]),
        t=p.times.copy(),
        version=version.astype(np.int64),
        settling=np.zeros(n, dtype=bool),
        q=q,
        q_target=q,
        q_command=q,
        x_task=np.zeros((n, SETUP.dims.n_task)),
        lateness_ns=np.zeros(n, dtype=np.int64),
    )


def test_a_forged_unsafe_ack_of_a_used_version_is_ignored_not_a_crash(learner):
    service, _, _ = learner
    plan = service.plan
    v0 = min(plan.versions)
    service._dispatch(_state(service, v0))
    plan.weights = plan.weights + 1e-3
    service._publish_correction()  # a correction the daemon accepted and executed
    v1 = service.version
    service._dispatch(m.PolicyAck(version=v1, accepted=True))
    service._dispatch(m.PolicyAck(version=v1, accepted=False, refusal="unsafe", reason="forged"))
    service._dispatch(m.PolicyAck(version=10**6, accepted=False, refusal="unsafe", reason="x"))
    service._dispatch(_record(service, [v0, v1]))
    service._finish_at = 0.0
    service._tick()  # evaluates the record (it used to raise KeyError: the version was deleted)
    assert service.rollouts == 1
    assert service.ignored_acks >= 2


def test_a_started_rollout_that_never_comes_back_is_planned_again(learner):
    service, _, _ = learner
    v0 = min(service.plan.versions)
    service._dispatch(_state(service, v0))
    assert service.plan.started
    end = time.monotonic() + service.primitive.times[-1] + 3.0
    while time.monotonic() < end and service.version == v0:
        service.step(0.05)
    assert service.version > v0 and not service.plan.started


def test_a_daemon_restart_mid_rollout_gets_the_roll_out_offered_again(learner):
    service, cfg, daemon = learner
    service.rollout_margin = 60.0  # the stall timer alone would be too slow here
    v0 = min(service.plan.versions)
    service._dispatch(_state(service, v0))
    daemon.close()  # kill -9 of the daemon: its liveliness token goes
    assert wait_for(lambda: (service.step(0.01), not service._daemons.alive)[1], 10.0)
    with open_bus(cfg, "daemon", SETUP.dims):
        assert wait_for(lambda: (service.step(0.01), service.version > v0)[1], 10.0)
    assert not service.plan.started


def test_a_press_during_a_ps_rollout_corrects_its_end_weights_not_the_movement(learner):
    """Alg. 4 in the learner process: the PS movement stays pure; the next roll-out starts
    from the correction — on the weights it ran or on w^[k], whichever the model rates
    better — if the model says the correction helped."""
    from dataclasses import replace

    from coachd.learning.hybrid import RolloutMode

    service, _, _ = learner
    plan = service.plan
    assert plan.mode is RolloutMode.POLICY_SEARCH  # the first roll-out explores by PS
    v0 = min(plan.versions)
    start = plan.weights.copy()
    now = time.time()
    path = service.primitive.rollout(start).x
    for i in range(1, 40):  # the daemon runs it, 10 ms a sample
        st = replace(_state(service, v0), rollout_time=0.01 * i, sample=i, stamp=now)
        service._dispatch(replace(st, q=path[i - 1], q_target=path[i - 1]))
    service._dispatch(m.Advice(h=np.array([0, 1], dtype=np.int8), pressed_at=now))
    assert plan.corrections == 1 and plan.advised
    assert service.version == v0 and set(plan.versions) == {v0}  # nothing sent to the daemon
    corrected = plan.weights.copy()
    assert not np.array_equal(corrected, start)
    service._dispatch(_record(service, [v0]))
    service._finish_at = 0.0
    service._tick()
    assert service.learner.rollouts == 1
    cost = service._policy_cost
    mean = service.learner.mean_weights  # no update yet: w^[0]
    carried = min((corrected, mean + (corrected - start)), key=cost)
    helped = cost(carried) < 0.99 * min(cost(start), cost(mean))
    nxt = service.plan
    assert nxt.mode is (RolloutMode.COACH if helped else RolloutMode.POLICY_SEARCH)
    if helped:
        np.testing.assert_allclose(nxt.weights, carried)
