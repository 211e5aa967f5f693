import numpy as np

from coachd.daemon.timing import STAGES, CycleStats, Pacer
from coachd.learning.dmp import DMP


def test_cycle_stats_count_late_and_missed_cycles_and_runs_of_misses():
    stats = CycleStats(0.001, capacity=16, late_threshold=100e-6)
    for lateness in (0, 50_000, 150_000, 1_000_000, 2_500_000, 0, 1_200_000):
        stats.record(lateness, 10_000)
    assert stats.cycles == 7
    assert stats.late_cycles == 4
    assert stats.missed == 3
    assert stats.max_consecutive == 2
    s = stats.summary()
    assert s.lateness_max_us == 2500.0 and s.work_p50_us == 10.0


def test_stage_costs_are_differences_of_stamps():
    stats = CycleStats(0.001, capacity=4)
    stamps = np.array([110, 150, 0, 180, 400], dtype=np.int64)  # the filter did not run
    stats.record(0, 300, 100, stamps)
    s = stats.summary()
    assert dict(zip(STAGES, (10.0, 40.0, 0.0, 30.0, 220.0), strict=True)) == {
        k: v * 1e3 for k, v in s.stage_p50_us.items()
    }


def test_pacer_skips_deadlines_it_overran_instead_of_bursting():
    import time

    pacer = Pacer(0.002)
    pacer.start()
    pacer.wait()
    time.sleep(0.0105)  # five periods of work
    due = pacer.deadline
    late = pacer.wait()
    assert late >= 4 * pacer.period_ns
    # the next deadline is the first one after the clock the wait read (due + late), on the
    # same grid: no burst of back-to-back cycles (asserted against that reading, not against
    # a later clock, which a busy machine can push past a deadline this close)
    woke = due + late
    assert woke < pacer.deadline <= woke + pacer.period_ns
    assert (pacer.deadline - due) % pacer.period_ns == 0


def test_stepper_velocity_and_acceleration_match_the_vectorised_rollout():
    dmp = DMP([0.0, 1.0], [1.0, 0.0], duration=0.5, dt=0.002)
    dmp.weights = np.random.default_rng(0).normal(0, 30, dmp.layout.shape)
    tr = dmp.rollout()
    st = dmp.stepper()
    for i in range(dmp.n_samples):
        st.step(dmp.weights)
        np.testing.assert_allclose(st.velocity, tr.xd[i], atol=1e-9)
        np.testing.assert_allclose(st.acceleration, tr.xdd[i], atol=1e-6)


def test_each_missed_deadline_is_told_by_its_cause():
    period = 1_000_000
    stats = CycleStats(0.001, capacity=64)
    quiet = np.array([10, 20, 30, 40, 50], dtype=np.int64)
    for _ in range(20):  # the medians: every stage runs
        stats.record(0, 150, 0, quiet)
    stats.record(period, 150, 0, quiet, wake_ns=period)  # the kernel woke it late
    stats.record(period, 150, 0, quiet, gil_ns=period)  # another thread held the GIL
    stats.record(0, 150 * 20_000, 0, quiet * 20_000)  # every stage slower at once: a stall
    stats.record(period, 150, 0, quiet)  # ... makes the next cycle miss
    slow_gate = quiet.copy()
    slow_gate[3] = 900_000
    stats.record(0, 900_100, 0, np.cumsum(slow_gate))  # one part ran long: ours
    stats.record(period, 150, 0, quiet)
    stats.record(period, 150, 0, quiet, between_ns=period)  # publishing between cycles
    stats.record(period, 150, 0, quiet, flags=2)  # planning in the slack ran past
    causes = stats.summary().miss_causes
    assert {k: v for k, v in causes.items() if v} == {
        "woken_late": 1,
        "gil_wait": 1,
        "stall": 1,
        "overrun": 1,
        "between_cycles": 1,
        "slack_work": 1,
    }


def test_the_pacer_tells_a_wait_for_the_gil_from_a_late_wake_up():
    import threading

    import pytest

    pytest.importorskip("coachd_native")
    stop = threading.Event()

    def hold_the_gil() -> None:  # pure Python: it lets go only when the interpreter asks
        while not stop.is_set():
            pass

    pacer = Pacer(0.002, spin=200e-6)
    pacer.start()
    holder = threading.Thread(target=hold_the_gil)
    holder.start()
    waits = []
    try:
        for _ in range(20):
            pacer.wait()
            waits.append(pacer.gil_wait_ns)
    finally:
        stop.set()
        holder.join()
    # with another thread running Python, the loop woke in time and then waited for the GIL
    # (up to the switch interval): the wait is told as such, not as a late wake-up
    assert max(waits) > 100_000, waits
    assert pacer.woke_late_ns >= 0


def test_a_miss_the_hypervisors_steal_covers_is_told_as_its():
    from coachd.daemon.timing import StealMonitor

    period, ms = 2_000_000, 1_000_000
    stats = CycleStats(0.002, capacity=64)
    quiet = np.array([10, 20, 30, 40, 50], dtype=np.int64)
    t = 1_000 * ms  # the clock when the run began
    for k in range(50):
        stats.record(0, 150, t + k * period, quiet)
    late = 3 * ms
    # three late wake-ups, on CPU 1: at 200 ms, 400 ms and 600 ms into the run
    for at in (200, 400, 600):
        stats.record(late, 150, t + at * ms, quiet, wake_ns=late, cpu=1)
    # steal (10 ms ticks) sampled every 4 ms: CPU 1 lost a tick right after the first miss,
    # CPU 0 (not the loop's) one after the second, and nothing near the third
    times = t + np.arange(0, 800 * ms, 4 * ms)
    steal = np.zeros((times.size, 2), dtype=np.int64)
    steal[times >= t + 204 * ms, 1] += 1
    steal[times >= t + 404 * ms, 0] += 1
    monitor = StealMonitor.from_samples(times, steal, 10 * ms, "recorded")
    s = stats.summary(monitor)
    assert {k: v for k, v in s.miss_causes.items() if v} == {"hypervisor": 1, "woken_late": 2}
    assert [m["cause"] for m in s.misses] == ["hypervisor", "woken_late", "woken_late"]
    assert s.misses[0]["steal_in_window_ms"] == [0.0, 10.0]
    assert s.misses[1]["steal_in_window_ms"] == [10.0, 0.0]
    assert 0.0 < s.steal_chance < 0.2  # one tick per CPU in 0.8 s: rare in a 25 ms window
    assert abs(s.steal_expected_shown - 3 * 0.3) < 1e-9  # 3 ms pauses: each shows w.p. 0.3
    # without steal samples the same misses are classed as before
    assert stats.summary().miss_causes["woken_late"] == 3


def test_the_steal_sampler_reads_each_cpus_steal_time():
    import os
    import time

    import pytest

    pytest.importorskip("coachd_native")
    from coachd.daemon.timing import StealMonitor

    monitor = StealMonitor(capacity=64)
    if not monitor.sampling:
        pytest.skip(monitor.description)  # no per-CPU steal in /proc/stat here
    time.sleep(0.1)
    monitor.stop()
    t, steal = monitor._rows()
    assert t.size >= 3 and (np.diff(t) > 0).all()  # its thread sampled on its own
    assert (steal[:, : os.cpu_count()] >= 0).all() and (np.diff(steal, axis=0) >= 0).all()
    stolen = monitor.stolen_ns(int(t[0]), int(t[-1]))
    assert stolen is not None and stolen.shape == (steal.shape[1],)
    assert monitor.stolen_ns(int(t[0]) - 1, int(t[-1])) is None  # before its first sample


def test_the_kernels_preemption_model_is_read_where_the_kernel_tells_it():
    from coachd.daemon.realtime import kernel_preemption, preemption_from

    active = "none voluntary (full) lazy\n"
    assert preemption_from(active, "preempt=none", "CONFIG_PREEMPT_NONE=y") == (
        "full",
        "sched/preempt",
    )
    assert preemption_from(None, "quiet preempt=voluntary ro", "CONFIG_PREEMPT_NONE=y") == (
        "voluntary",
        "kernel command line",
    )
    # a PREEMPT_DYNAMIC kernel booted without preempt=: its built-in default
    config = "CONFIG_PREEMPT_BUILD=y\nCONFIG_PREEMPT_NONE=y\n# CONFIG_PREEMPT is not set\n"
    assert preemption_from(None, "console=ttyS0 quiet", config) == ("none", "kernel config")
    assert preemption_from(None, None, "CONFIG_PREEMPT_RT=y\n") == ("rt", "kernel config")
    assert preemption_from(None, None, "# CONFIG_PREEMPT is not set\n") is None
    assert kernel_preemption()  # one line, whatever this machine's kernel tells
