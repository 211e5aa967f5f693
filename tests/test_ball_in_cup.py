"""Ball-in-a-cup: the cost (eq. 9–10) on hand-made ball paths, catching, the toy, the teacher."""

from __future__ import annotations

import dataclasses
import time

import msgpack
import numpy as np
import pytest

from coachd.bus.messages import Observation
from coachd.bus.schema import BusMessageError, Dims, decode, encode
from coachd.bus.session import BusConfig, open_bus, wait_for
from coachd.daemon.dry_run import DaemonPreview
from coachd.errors import ParameterError
from coachd.launch.processes import free_port
from coachd.learning.ball_in_cup import observations_from_path, run_ball_in_cup
from coachd.learning.tasks.ball_in_cup import (
    BallInCupTask,
    BallPath,
    ball_path_from_frames,
    highest_point,
    is_caught,
    outcome,
    rim_crossing,
)
from coachd.learning.tasks.ball_in_cup_teacher import BallInCupSpectator, SpectatorConfig
from coachd.robots.ball_in_cup import BIG_CUP, SMALL_CUP, ToyParams

G = 9.81
RIM = np.array([0.65, 0.0, 0.90])
TOY = ToyParams()
L = TOY.hanging_distance


def ballistic(rate: float, *, v_up: float, lateral: tuple[float, float], t_end: float = 1.2):
    """A ball thrown up from the hanging position beside a still cup, sampled at ``rate``."""
    t = np.arange(0.0, t_end, 1.0 / rate)
    start = RIM + np.array([0.0, 0.0, -L])
    z = start[2] + v_up * t - 0.5 * G * t**2
    x = start[0] + lateral[0] * t
    y = start[1] + lateral[1] * t
    ball = np.stack([x, y, z], axis=1)
    return BallPath(t, ball, np.tile(RIM, (t.size, 1)))


def cost(path: BallPath, alpha: float = 100.0):
    return outcome(path, alpha=alpha, hanging_distance=L, cup=TOY)


def test_rim_crossing_is_eq_9_at_the_downward_crossing() -> None:
    v_up = 3.6  # rises 0.66 m: above the rim (0.51 m up), then down through it
    lateral = (0.05, -0.03)  # m/s drift: the ball comes down beside the cup's centre
    path = ballistic(120.0, v_up=v_up, lateral=lateral)
    out = cost(path)
    # analytic: z(t) = z0 + v t − g t²/2 = rim → the later root
    disc = np.sqrt(v_up**2 - 2 * G * L)
    t_c = (v_up + disc) / G
    miss = -np.array(lateral) * t_c
    assert out.term == "rim_crossing"
    assert out.event_time == pytest.approx(t_c, abs=1e-4)
    np.testing.assert_allclose(out.miss, miss, atol=1e-5)
    assert out.reward == pytest.approx(np.exp(-100.0 * miss @ miss), rel=1e-4)
    assert out.cost == -out.reward
    assert -1.0 <= out.cost < 0.0


def test_a_ball_that_never_rises_scores_its_relative_height_eq_10() -> None:
    still = ballistic(120.0, v_up=0.0, lateral=(0.0, 0.0), t_end=0.5)
    hanging = BallPath(still.t, np.tile(RIM - [0, 0, L], (still.t.size, 1)), still.rim)
    assert cost(hanging).term == "height"
    assert cost(hanging).cost == pytest.approx(1.0)  # −(−L / L): the worst
    path = ballistic(120.0, v_up=2.0, lateral=(0.0, 0.0))  # peak 0.204 m up, under the rim
    out = cost(path)
    peak = 2.0**2 / (2 * G)
    assert out.term == "height"
    assert out.peak_height == pytest.approx(peak - L, abs=1e-9)
    assert out.event_time == pytest.approx(2.0 / G, abs=1e-9)
    assert out.cost == pytest.approx(-(peak - L) / L, abs=1e-9)
    assert 0.0 < out.cost < 1.0


def test_rising_above_the_rim_but_missing_is_costlier_than_a_centred_fall() -> None:
    centred = cost(ballistic(120.0, v_up=3.6, lateral=(0.0, 0.0)))
    missed = cost(ballistic(120.0, v_up=3.6, lateral=(0.4, 0.0)))  # 0.25 m beside at t_c
    assert centred.term == missed.term == "rim_crossing"
    assert centred.cost == pytest.approx(-1.0)
    assert missed.cost > centred.cost
    assert missed.cost < 0.0  # still better than never reaching the rim
    assert not missed.caught


@pytest.mark.parametrize("v_up", [2.0, 3.3, 3.6])
def test_the_cost_does_not_depend_on_the_sampling_rate(v_up: float) -> None:
    lateral = (0.05, 0.02)
    rates = (60, 120, 240, 1000)
    costs = [cost(ballistic(rate, v_up=v_up, lateral=lateral)).cost for rate in rates]
    assert np.ptp(costs) < 1e-3 * max(1.0, abs(costs[-1]))
    # and resampling one recorded path gives the same as recording at that rate
    fine = ballistic(1000.0, v_up=v_up, lateral=lateral)
    assert cost(fine.resampled(120.0)).cost == pytest.approx(costs[1], abs=1e-3)


def test_the_rollout_cost_sits_on_its_last_sample_for_policy_search() -> None:
    """PI²'s cost-to-go must be the roll-out's cost at every step, whenever the ball peaked.

    On the event's sample, an early-peaking ball (cost ~ +1, the worst) had a
    cost-to-go of 0 — the best — at every later step.
    """
    task = BallInCupTask()
    n = 211
    early = ballistic(120.0, v_up=1.0, lateral=(0.0, 0.0))  # peaks at 0.1 s, under the rim
    late = ballistic(120.0, v_up=3.6, lateral=(0.05, -0.03))  # crosses the rim at ~0.6 s
    for path in (early, late):
        steps, out = task.cost_of(path, n)
        assert steps.step_costs[-1] == pytest.approx(out.cost)
        assert np.count_nonzero(steps.step_costs) == 1
        assert steps.total == pytest.approx(out.cost)


def test_highest_point_refines_between_samples() -> None:
    path = ballistic(30.0, v_up=2.0, lateral=(0.0, 0.0))  # coarse: 33 ms between samples
    t_h, peak = highest_point(path)
    assert t_h == pytest.approx(2.0 / G, abs=1e-9)
    assert peak == pytest.approx(2.0**2 / (2 * G) - L, abs=1e-9)


def test_a_path_without_a_downward_crossing_has_none() -> None:
    assert rim_crossing(ballistic(120.0, v_up=2.0, lateral=(0, 0))) is None
    # still rising when the recording stops: above the rim, no crossing, scored 0
    rising = ballistic(120.0, v_up=3.6, lateral=(0, 0), t_end=0.25)
    out = cost(rising)
    assert out.term == "in_flight" and out.cost == 0.0


def test_catch_is_the_ball_inside_the_cup_at_the_end() -> None:
    t = np.linspace(0, 1, 10)
    rim = np.tile(RIM, (10, 1))
    inside = rim + np.array([0.01, 0.0, -BIG_CUP.depth + 0.02])
    assert is_caught(BallPath(t, np.tile(inside[0], (10, 1)), rim), 0.04, BIG_CUP.depth)
    # the same spot is outside the small cup's wall if off-centre by more than its radius
    off = rim + np.array([0.03, 0.0, -0.03])
    assert is_caught(BallPath(t, off.copy(), rim), BIG_CUP.inner_radius, BIG_CUP.depth)
    assert not is_caught(BallPath(t, off.copy(), rim), SMALL_CUP.inner_radius, SMALL_CUP.depth)
    below = rim + np.array([0.0, 0.0, -0.3])
    assert not is_caught(BallPath(t, below.copy(), rim), 0.04, BIG_CUP.depth)


def test_bad_paths_are_refused() -> None:
    t = np.array([0.0, 0.1, 0.1])
    with pytest.raises(ParameterError, match="increasing"):
        BallPath(t, np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="finite"):
        BallPath(np.arange(3.0), np.full((3, 3), np.nan), np.zeros((3, 3)))


def test_the_toy_hangs_still_and_a_static_policy_scores_one() -> None:
    task = BallInCupTask(duration=0.6, settle=0.2)
    prim = task.initial_primitive()
    sim = task.simulate(prim.rollout())
    path = sim.path()
    out = task.outcome(path)
    assert out.term == "height"
    assert out.cost == pytest.approx(1.0, abs=2e-3)
    # the rim stays where the policy holds it, upright, within the IK's tolerance
    np.testing.assert_allclose(path.rim, np.tile(task.start_rim, (path.t.size, 1)), atol=1e-5)
    assert sim.limits.velocity < 1e-6
    assert abs(path.t[1] - path.t[0] - 1 / 120) < 1e-9  # observed at the mocap rate


@pytest.mark.parametrize("judge_at", ["rim", "apex"])
def test_the_spectator_corrects_a_lateral_miss_after_a_reaction_time(judge_at: str) -> None:
    cfg = SpectatorConfig(engagement=1.0, seed=1, judge_at=judge_at)
    teacher = BallInCupSpectator(cfg, BIG_CUP.inner_radius)
    teacher.begin_episode(0)
    teacher.needs_height = False
    path = ballistic(120.0, v_up=3.6, lateral=(0.0, 0.3))  # comes down 0.16 m to the +y side
    got = []
    for i in range(path.t.size):
        got += teacher.observe(path.t[i], path.ball[i], path.rim[i])
    assert len(got) == 1
    press = got[0]
    assert press.h[1] == 1.0  # move the cup toward the ball (+y)
    assert cfg.reaction_min <= press.t - press.t_observed <= cfg.reaction_max
    # apex: at the top of the flight, predicting where the ball will land; rim: when it
    # passes the rim's height going down, seeing where it passes
    down = (3.6 + np.sqrt(3.6**2 - 2 * G * L)) / G
    judged = 3.6 / G if judge_at == "apex" else down
    assert press.t_observed == pytest.approx(judged, abs=1.5 / 120)


def test_the_spectator_sees_depth_poorly_and_lets_a_clean_catch_be() -> None:
    teacher = BallInCupSpectator(SpectatorConfig(engagement=1.0, seed=2), BIG_CUP.inner_radius)
    signs = []
    for episode in range(40):  # a 3 cm miss in depth: about its depth noise
        teacher.begin_episode(episode)
        teacher.needs_height = False
        path = ballistic(120.0, v_up=3.6, lateral=(0.1, 0.0))
        for i in range(path.t.size):
            for p in teacher.observe(path.t[i], path.ball[i], path.rim[i]):
                signs.append(p.h[0])
    wrong_or_none = 40 - sum(1 for s in signs if s == 1.0)
    assert wrong_or_none >= 5  # often unsure (looks caught) or wrong in depth …
    lateral = BallInCupSpectator(SpectatorConfig(engagement=1.0, seed=2), BIG_CUP.inner_radius)
    right = 0
    for episode in range(40):  # … the same miss laterally: always seen, always right
        lateral.begin_episode(episode)
        lateral.needs_height = False
        path = ballistic(120.0, v_up=3.6, lateral=(0.0, 0.1))
        for i in range(path.t.size):
            seen = lateral.observe(path.t[i], path.ball[i], path.rim[i])
            right += sum(p.h[1] == 1.0 for p in seen)
    assert right == 40


def test_the_spectator_pumps_with_the_swing_when_the_ball_stayed_low() -> None:
    teacher = BallInCupSpectator(SpectatorConfig(engagement=1.0, seed=3), BIG_CUP.inner_radius)
    teacher.begin_episode(0)
    teacher.needs_height = True  # the last roll-out's ball stayed under the rim
    t = np.arange(0, 2.0, 1 / 120)
    # a lateral pendulum swing of 0.2 m under a still cup
    y = 0.2 * np.sin(2 * np.pi * t / 1.35)
    ball = np.stack([np.full_like(t, RIM[0]), y, np.full_like(t, RIM[2] - L)], axis=1)
    presses = []
    for i in range(t.size):
        presses += teacher.observe(t[i], ball[i], RIM)
    assert len(presses) >= 3
    for p in presses:  # pressed the way the ball was moving when seen
        vy = 0.2 * 2 * np.pi / 1.35 * np.cos(2 * np.pi * p.t_observed / 1.35)
        if abs(vy) > 0.2:
            assert p.h[1] == np.sign(vy)
        assert p.h[2] == 0.0


# -- observations on the bus ------------------------------------------------------

DIMS = Dims(n_joints=7, n_task=3, n_dims=3, n_basis=15)


def test_observations_round_trip_and_give_the_same_cost() -> None:
    path = ballistic(120.0, v_up=3.6, lateral=(0.05, -0.02))
    t0 = 1_700_000_000.0
    frames = observations_from_path(path, t0)
    wire = [encode(f, "tracker-test", i + 1, t0 + 1.0) for i, f in enumerate(frames)]
    back = [decode(Observation, w, DIMS) for w in wire]
    assert (back[3].frame, back[3].captured_at, back[3].bodies) == (
        3,
        t0 + 3 / 120,
        frames[3].bodies,
    )
    assert back[3].sender == "tracker-test"
    np.testing.assert_array_equal(back[3].positions, frames[3].positions)
    # shuffled, duplicated, one frame with the ball occluded: the same path, the same cost
    occluded = Observation(
        frame=999,
        captured_at=t0 + 0.5 / 120,
        bodies=("ball", "cup_rim"),
        positions=np.zeros((2, 3)),
        tracked=np.array([False, True]),
    )
    rebuilt = ball_path_from_frames([*back[::-1], back[10], occluded], t0)
    np.testing.assert_allclose(rebuilt.t, path.t, atol=1e-6)
    np.testing.assert_allclose(rebuilt.ball, path.ball)
    assert cost(rebuilt).cost == pytest.approx(cost(path).cost, abs=1e-9)
    assert back[0].position("wand") is None


def _frame(**change: object) -> dict:
    good = Observation(
        frame=1,
        captured_at=1.7e9,
        bodies=("ball", "cup_rim"),
        positions=np.zeros((2, 3)),
        tracked=np.ones(2, dtype=bool),
    )
    env = msgpack.unpackb(encode(good, "tracker-test", 1, 1.7e9), raw=False)
    env["body"].update(change)
    return env


def _array(a: np.ndarray, dtype: str = "<f8") -> dict:
    return {"dtype": dtype, "shape": list(a.shape), "data": a.astype(dtype).tobytes()}


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"bodies": ["ball"]}, "1 bodies, 2 positions"),
        ({"bodies": ["ball", "ball"]}, "unique"),
        ({"bodies": ["ball", ""]}, "unique"),
        ({"positions": _array(np.full((2, 3), np.nan))}, "NaN"),
        ({"positions": _array(np.full((2, 3), 1e3))}, "100 m"),
        ({"positions": _array(np.zeros((2, 2)))}, "shape"),
        ({"positions": _array(np.zeros((2, 3)), "<i8")}, "dtype"),
        ({"tracked": _array(np.ones(3, dtype=bool), "|b1")}, "3 tracked"),
        ({"frame": -1}, "outside"),
        ({"captured_at": "now"}, "expected a number"),
        ({"exposure": 1.0}, "unknown field"),
    ],
)
def test_malformed_observations_are_refused_with_the_reason(change: dict, reason: str) -> None:
    payload = msgpack.packb(_frame(**change), use_bin_type=True)
    with pytest.raises(BusMessageError, match=reason):
        decode(Observation, payload, DIMS)


def test_too_few_tracked_frames_are_refused() -> None:
    frames = observations_from_path(ballistic(120.0, v_up=2.0, lateral=(0, 0), t_end=0.05), 0.0)
    rim_lost = [
        Observation(
            frame=f.frame,
            captured_at=f.captured_at,
            bodies=f.bodies,
            positions=f.positions,
            tracked=np.array([True, i < 2]),
        )
        for i, f in enumerate(frames)
    ]
    with pytest.raises(ParameterError, match=">= 3 frames"):
        ball_path_from_frames(rim_lost, 0.0)


def test_tracker_frames_travel_over_the_bus_and_junk_is_refused() -> None:
    """A tracker (here the simulation's frames) publishes; the learner's task rebuilds the path."""
    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}")
    path = ballistic(120.0, v_up=3.6, lateral=(0.05, -0.02))
    t0 = time.time()
    with open_bus(cfg, "learner", DIMS) as learner, open_bus(cfg, "daemon", DIMS) as tracker:
        inbox = learner.inbox(Observation, capacity=1024)
        assert wait_for(lambda: tracker.presence("learner").poll(), 5.0)
        time.sleep(0.2)
        tracker.put_raw(Observation, b"\x93junk")
        for frame in observations_from_path(path, t0):
            tracker.send(frame)
        got: list[Observation] = []
        assert wait_for(lambda: got.extend(inbox.poll(256)) or len(got) >= path.t.size, 5.0)
        assert inbox.rejected >= 1
    rebuilt = ball_path_from_frames(got, t0)
    assert cost(rebuilt).cost == pytest.approx(cost(path).cost, abs=1e-6)


@pytest.mark.slow
def test_a_short_hybrid_run_improves_on_a_demonstration_that_misses() -> None:
    """Alg. 4 end to end on MuJoCo roll-outs: the person corrects, PI² updates once."""
    run = run_ball_in_cup(
        BallInCupTask(),
        method="hybrid",
        start="demo",
        n_rollouts=10,
        seed=3,
        preview=DaemonPreview.ball_in_cup("big"),
    )
    assert run.initial_cost > -0.5  # the demonstration tosses the ball over the rim and misses
    assert run.presses.sum() > 0 and run.guided.any()  # corrections, COACH roll-outs …
    assert not run.guided.all()  # … and PS exploration
    assert run.final_cost < run.initial_cost - 0.05  # the updated mean lands the ball closer
    # the policy after each roll-out, without exploration: the demonstration's until the
    # update at roll-out 10 (K = 10), the final policy after it
    assert run.policy_cost.shape == run.policy_caught.shape == (10,)
    assert np.all(run.policy_cost[:9] == run.initial_cost)
    assert run.policy_cost[-1] == run.final_cost


def test_from_scratch_the_hybrid_follows_the_person_pumping_and_pi2_keeps_the_swing() -> None:
    """Alg. 4 from a still cup: corrections that gain a fraction of a % earn guidance.

    Eq. 10 is second-order flat there (the ball rises ~ Lθ²/2), so a relative
    1 % bar switched guidance off after every PS roll-out; and with the cost on
    the peak's sample, PI²'s update kept none of the pumped swing.
    """
    run = run_ball_in_cup(
        BallInCupTask(),
        method="hybrid",
        start="scratch",
        n_rollouts=10,
        seed=2,
        preview=DaemonPreview.ball_in_cup("big"),
    )
    assert run.initial_cost == pytest.approx(1.0, abs=1e-3)  # the ball hangs: eq. 10's worst
    assert run.guided.sum() >= 6  # the person's pumping is followed roll-out after roll-out
    assert np.all(np.diff(run.cost[run.guided]) < 0)  # each guided swing higher than the last
    assert run.policy_cost[-1] < 0.95  # PI²'s update at roll-out 10 keeps the swing


def test_the_learner_costs_a_rollout_from_its_tracker_frames_on_the_state_clock() -> None:
    """Frames in any order, with some before the roll-out began; the clock from the states."""
    from types import SimpleNamespace

    from coachd.learner.observations import ObservedRollout

    task = BallInCupTask()
    path = ballistic(120.0, v_up=3.6, lateral=(0.03, -0.02), t_end=1.2)
    start = 1_700_000_000.0  # wall clock of the roll-out's first sample
    observed = ObservedRollout(task)
    observed.begin()
    before = observations_from_path(BallPath(path.t - 0.5, path.ball, path.rim), start)[:30]
    for frame in [*reversed(observations_from_path(path, start)), *before[:20]]:
        observed.add(frame)
    for k in range(50):  # states stamped a few ms after their cycle, one very late
        late = 0.2 if k == 7 else 0.002
        st = SimpleNamespace(executing=True, stamp=start + 0.02 * k + late, rollout_time=0.02 * k)
        observed.on_state(st)
    n = task.primitive().n_samples
    got = observed.cost(n)
    want, out = task.cost_of(path, n)
    assert got.total == pytest.approx(want.total, abs=1e-3)
    seen = observed.outcome_components()
    assert seen["caught"] == float(out.caught)
    assert seen["peak_height"] == pytest.approx(out.peak_height, abs=1e-3)
    observed.begin()  # the next roll-out: nothing of this one is left
    with pytest.raises(ParameterError, match="start time is unknown"):
        observed.cost(n)


def test_the_daemon_simulates_the_toy_and_its_tracker_holding_the_cup_upright() -> None:
    """One roll-out of the demonstration through the daemon's own chain, in this process."""
    import mujoco

    from coachd.config.loader import resolve
    from coachd.daemon.core import Phase
    from coachd.daemon.setup import build_core, sim_setup
    from coachd.learner.setup import learning_setup

    loaded = resolve("sim-ball-in-cup")
    setup = sim_setup(loaded, pace=False)
    task = learning_setup(loaded).task
    core = build_core(setup)
    driver = core.driver
    core.start()
    core.arm()
    for _ in range(50):
        core.cycle()
    d, m = driver.data, driver.model
    ball_dof = m.jnt_dofadr[m.joint("ball_free").id]
    d.qvel[ball_dof : ball_dof + 3] = (0.5, -0.3, 0.2)  # knocked before the roll-out …
    core.start_rollout()
    frames, tilt, first = [], 0.0, None
    while not (core.rollouts >= 1 and core.phase is Phase.ARMED):
        core.cycle()
        tracker = driver.tracker
        if tracker.fresh:
            tracker.fresh = False
            frames.append(
                Observation(
                    frame=tracker.frame,
                    captured_at=float(d.time),
                    bodies=tracker.bodies,
                    positions=tracker.positions.copy(),
                    tracked=tracker.tracked.copy(),
                )
            )
        if core.phase is Phase.EXECUTING:
            if first is None:  # … steadied when it begins, hanging below the cup
                first = np.array(d.qvel[ball_dof : ball_dof + 3])
            axis = d.xmat[m.body("cup").id].reshape(3, 3)[:, 2]
            tilt = max(tilt, float(np.degrees(np.arccos(min(1.0, axis[2])))))
        assert core.stats.cycles < 20_000
    core.close()
    assert first is not None and np.abs(first).max() < 0.05
    assert tilt < 1.0  # degrees: the IK keeps the cup's axis vertical through the swing
    start = float(core.execution_start)  # the driver's clock is the frames' here
    moved = [f for f in frames if f.captured_at >= start]
    expected = 120 * (task.duration + task.settle)
    assert abs(len(moved) - expected) <= 3
    _, out = task.cost_from_frames(frames, start, task.primitive().n_samples)
    assert out.peak_height > 0.0 and out.term == "rim_crossing"  # tossed above the rim
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, "string") >= 0


def _too_fast(weights: np.ndarray) -> np.ndarray:
    """The demonstration with a 30 cm sideways jerk of the rim: over A1's speed limit."""
    w = weights.copy()
    w[1, 10:14] += 0.3
    return w


def test_the_benchmark_refuses_a_policy_over_the_limits_as_the_daemon_does() -> None:
    """The benchmark's preview and the sim-ball-in-cup daemon's own core give one answer."""
    from coachd.config.loader import resolve
    from coachd.daemon.setup import build_core, sim_setup
    from coachd.learning.ball_in_cup import start_policy

    task = BallInCupTask()
    demo = start_policy(task, "demo", 0).weights
    core = build_core(sim_setup(resolve("sim-ball-in-cup"), pace=False))
    preview = DaemonPreview.ball_in_cup(task.cup)
    try:
        core.start()
        for version, weights in enumerate((demo, _too_fast(demo)), start=1):
            core.submit_policy(weights, version)
            on_daemon = core.executor.planner.outcomes[-1]
            in_benchmark = preview.plan(weights)
            assert on_daemon.version == version
            assert (in_benchmark is None) == on_daemon.accepted
            if not on_daemon.accepted:
                assert in_benchmark == on_daemon.reason
                assert "rad/s" in in_benchmark and "limit" in in_benchmark
    finally:
        core.close()
    assert on_daemon is not None and not on_daemon.accepted  # the jerk was refused


def test_a_refused_plan_never_runs_in_the_benchmark_and_is_planned_anew() -> None:
    """Exploration wide enough to ask for more than the joint speed limits: without the
    daemon's preview the motion filter clips it and the roll-out runs; with it, the plan
    is refused, planned anew as the learner process does, and what runs is within limits."""
    from coachd.learning.ball_in_cup import ball_in_cup_settings

    task = BallInCupTask()
    wide = dataclasses.replace(ball_in_cup_settings(4), exploration_std=0.05)
    kwargs = dict(method="ps", start="demo", n_rollouts=3, seed=0, settings=wide)
    clipped = run_ball_in_cup(task, **kwargs)
    checked = run_ball_in_cup(task, preview=DaemonPreview.ball_in_cup(task.cup), **kwargs)
    assert clipped.velocity_use.max() > 1.2  # asked beyond the limits, clipped, and run
    assert clipped.refused_plans.sum() == 0
    assert checked.refused_plans.sum() > 0  # refused, then planned anew
    assert checked.velocity_use.max() < 1.1  # the 50 Hz preview; between samples a little more
