"""The compiled planner (coachd_native.PathPlanner) against the Python planner.

A plan — IK along the Cartesian path, the spline through the samples, the preview, the
playback coefficients — must come out the same from both (positions to 1e-9 rad, velocities,
accelerations and coefficients to 1e-9 of their largest value): for whole roll-outs and for
corrections that keep the first samples, on recorded weights of three robots and on
hypothesis-generated ones; a refused plan is refused with the same reason and events. In
its own thread the job gives the very same plan as in the loop's slack, and a job
superseded while the thread computes it never reaches the loop.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coachd.config.loader import resolve
from coachd.daemon.core import Phase
from coachd.daemon.planner import Planner
from coachd.daemon.setup import build_core, sim_setup, with_loop
from coachd.safety.limits import SafetyRule

pytest.importorskip("coachd_native")
TOL = 1e-9


def planners(profile: str) -> tuple[Planner, Planner, np.ndarray]:
    """A Python and a compiled planner (slack mode) of the profile, and its initial weights."""
    setup = sim_setup(resolve(profile), pace=False)
    ref, comp = (build_core(with_loop(setup, kernel=k)) for k in ("reference", "compiled"))
    comp.executor.planner.use_compiled(threaded=False)
    assert not ref.executor.planner.compiled and comp.executor.planner.compiled
    return ref.executor.planner, comp.executor.planner, ref.executor.plan.weights.copy()


def plan(planner: Planner, weights: np.ndarray, keep: int):
    base = planner.active if keep >= 0 else None
    planner.submit(weights, 7, base, keep)
    planner.work(None)
    outcome = planner.outcomes.pop()
    ready, planner.ready = planner.ready, None
    return outcome, ready


def assert_same(a, b, what: str) -> None:
    oa, pa = a
    ob, pb = b
    assert oa.accepted == ob.accepted, (what, oa.reason, ob.reason)
    if not oa.accepted:
        assert ob.reason == oa.reason, what
        assert [e.rule for e in ob.events] == [e.rule for e in oa.events], what
        return
    np.testing.assert_allclose(pb.pos, pa.pos, rtol=0, atol=TOL, err_msg=what)
    for name in ("vel", "acc", "coef"):
        want = getattr(pa, name)
        scale = max(float(np.abs(want).max()), 1.0)
        np.testing.assert_allclose(getattr(pb, name), want, rtol=0, atol=TOL * scale, err_msg=what)
    assert (pb.version == pa.version).all() and (pb.steps == pa.steps).all(), what


@pytest.mark.parametrize("profile", ["sim-iiwa", "sim", "sim-ur5"])
def test_recorded_weights_give_the_same_plans_compiled_and_in_python(profile: str) -> None:
    ref, comp, w0 = planners(profile)
    rng = np.random.default_rng(11)
    n = ref.primitive.n_samples
    for k, keep in enumerate((-1, 3, n // 3, n // 2, n - 3)):
        w = w0 + rng.normal(0.0, 0.01, w0.shape) * (1 + k)
        assert_same(plan(ref, w, keep), plan(comp, w, keep), f"{profile}, keep {keep}")
    bad = w0.copy()
    bad[..., 3:7] -= 2000.0  # far out: the preview refuses it
    a, b = plan(ref, bad, -1), plan(comp, bad, -1)
    assert not a[0].accepted
    assert_same(a, b, f"{profile}, refused")


@pytest.fixture(scope="module")
def iiwa_planners():
    return planners("sim-iiwa")


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    scale=st.floats(1e-4, 0.3),
    seed=st.integers(0, 2**31),
    keep=st.integers(-1, 99),
)
def test_generated_weights_give_the_same_plans(iiwa_planners, scale, seed, keep) -> None:
    ref, comp, w0 = iiwa_planners
    w = w0 + np.random.default_rng(seed).normal(0.0, scale, w0.shape)
    assert_same(plan(ref, w, keep), plan(comp, w, keep), f"scale {scale}, keep {keep}")


def test_in_slices_or_in_its_thread_the_same_plan_and_a_superseded_job_is_dropped() -> None:
    setup = sim_setup(resolve("sim-iiwa"), pace=True)
    cores = [build_core(setup) for _ in range(3)]
    whole, sliced, threaded = (c.executor.planner for c in cores)
    whole.use_compiled(threaded=False)
    sliced.use_compiled(threaded=False)
    assert threaded.compiled  # the default: the compiled planner in its own thread
    w0 = cores[0].executor.plan.weights
    for p in (whole, sliced, threaded):
        p.submit(w0 + 0.01, 1, None, -1)
        p.submit(w0 - 0.01, 2, None, -1)  # supersedes version 1, perhaps mid-job
    whole.work(None)
    for p in (sliced, threaded):
        for _ in range(20_000):  # as the loop does it: a little work in each cycle's slack
            if not p.busy:
                break
            p.work(time.perf_counter_ns() + 30_000)
            time.sleep(1e-4)
        assert not p.busy
    for p in (whole, sliced, threaded):
        old, new = p.outcomes
        assert (old.version, old.accepted, old.reason) == (1, False, "superseded by 2")
        assert new.version == 2 and new.accepted
    assert sliced.units > 3  # it did take several slices
    for p in (sliced, threaded):
        np.testing.assert_array_equal(p.ready.pos, whole.ready.pos)
        np.testing.assert_array_equal(p.ready.coef, whole.ready.coef)


def test_a_correction_planned_in_the_thread_takes_over_the_remaining_horizon() -> None:
    setup = sim_setup(resolve("sim-iiwa"), pace=True)
    setup = with_loop(setup, max_consecutive_misses=10**6)  # a busy machine may stall
    core = build_core(setup)
    core.start()
    core.arm()
    core.start_rollout()
    core.run(20_000, until=lambda: core.phase is Phase.EXECUTING and core.executor.index > 20)
    at = core.executor.index
    core.submit_policy(core.executor.weights + 0.01, version=4)
    core.run(20_000, until=lambda: core.phase is not Phase.EXECUTING)
    core.close()
    (outcome,) = core.executor.planner.outcomes
    assert outcome.accepted, outcome.reason
    version = core.executor.plan.version
    switch = int(np.argmax(version == 4))
    assert at < switch and (np.diff(version) >= 0).all()
    assert core.gate.latched is None, core.gate.latched
    assert not [e for e in core.gate.events if e.rule is not SafetyRule.JOINT_WINDOW]


def test_a_job_its_thread_finished_after_it_was_superseded_is_never_taken() -> None:
    core = build_core(sim_setup(resolve("sim-iiwa"), pace=True))
    planner = core.executor.planner
    w0 = core.executor.plan.weights
    for version in range(1, 51):
        planner.submit(w0 + 0.01, version, None, -1)
        while planner._job is not None and not planner._in_thread:  # slices until the hand-over
            planner.work(time.perf_counter_ns() + 30_000)
        if planner._in_thread:
            break
        # the thread finished before the slice that launched it polled it (this process was
        # preempted in between): the job ended in that slice, so hand over another
        planner.ready = None
    assert planner._in_thread, "the job was never caught in the planner's thread"
    while planner._native.busy():  # the thread finishes it; nobody has taken it yet
        time.sleep(1e-4)
    planner.submit(w0 - 0.01, version + 1, None, -1)
    planner.collect()  # a cycle's start: nothing of the newer version is done, nothing planned
    assert planner.busy and planner.ready is None
    while planner.busy:
        planner.work(time.perf_counter_ns() + 30_000)
        planner.collect()
        time.sleep(1e-4)
    old, new = list(planner.outcomes)[-2:]
    assert (old.version, old.accepted) == (version, False)
    assert (new.version, new.accepted) == (version + 1, True)
    assert planner.ready.latest_version == version + 1


def test_a_robot_with_its_own_inverse_kinematics_keeps_the_python_planner() -> None:
    core = build_core(sim_setup(resolve("sim-ball-in-cup"), pace=False))
    planner = core.executor.planner
    why = planner.compiled_unsupported()
    assert planner.space == "cartesian" and why is not None and "UprightCupKinematics" in why
    assert not planner.compiled
    iiwa = build_core(sim_setup(resolve("sim-iiwa"), pace=False)).executor.planner
    assert iiwa.compiled_unsupported() is None and iiwa.compiled


def test_each_ik_sample_is_seeded_on_the_line_through_the_two_before_it(monkeypatch) -> None:
    """Seeded by extrapolation, a smooth Cartesian path takes one DLS step per sample (from the
    last solution alone it took two on most samples), in both planners."""
    from coachd.robots import kinematics

    ref, comp, w0 = planners("sim-iiwa")
    w = w0 + np.random.default_rng(3).normal(0.0, 0.01, w0.shape)
    n = comp.primitive.n_samples
    keep = n // 3
    plan(comp, w, keep)
    samples, steps = comp._report[12], comp._report[11]
    assert samples == n - keep - 1
    assert steps <= 1.1 * samples, (steps, samples)
    solves = []  # the Python planner's DLS steps: one small solve each
    solve_small = kinematics._solve_small
    monkeypatch.setattr(
        kinematics, "_solve_small", lambda a, e: solves.append(1) or solve_small(a, e)
    )
    plan(ref, w, keep)
    assert len(solves) <= 1.1 * samples, (len(solves), samples)
