"""The kernel trace's parsing and per-miss attribution, on hand-made trace lines."""

from __future__ import annotations

import os
import threading

import pytest

from coachd.daemon.kernel_trace import (
    attribute,
    parse_trace,
    task_label,
    verdict_class,
)

HEADER = """# tracer: nop
#
# entries-in-buffer/entries-written: 9/9   #P:2
#           TASK-PID     CPU#  |||||  TIMESTAMP  FUNCTION
#              | |         |   |||||     |         |
"""
LOOP = 4242  # the loop thread's tid
S = 100.0  # seconds: the trace's origin (CLOCK_MONOTONIC)


def at(ms: float) -> str:
    return f"{S + ms / 1e3:.6f}"


def switch(cpu: int, ms: float, prev: tuple[str, int], nxt: tuple[str, int], prio=120) -> str:
    pc, pp = prev
    nc, np_ = nxt
    head = f"{pc}-{pp}" if pp else "<idle>-0"
    return (
        f"  {head:>20}  [{cpu:03d}] d..2.  {at(ms)}: sched_switch: prev_comm={pc} "
        f"prev_pid={pp} prev_prio=120 prev_state=S ==> next_comm={nc} next_pid={np_} "
        f"next_prio={prio}"
    )


def line(cpu: int, ms: float, task: tuple[str, int], event: str, body: str) -> str:
    comm, pid = task
    head = f"{comm}-{pid}" if pid else "<idle>-0"
    return f"  {head:>20}  [{cpu:03d}] d.h1.  {at(ms)}: {event}: {body}"


def wakeup(cpu: int, ms: float, task: tuple[str, int], target: int) -> str:
    return line(
        cpu, ms, task, "sched_wakeup", f"comm=python3 pid={LOOP} prio=19 target_cpu={target:03d}"
    )


IDLE1 = ("swapper/1", 0)
LOOPT = ("python3", LOOP)
KDAMOND = ("kdamond.0", 77)
ZENOH = ("rx-2", 5001)


def ns(ms: float) -> int:
    return round((S + ms / 1e3) * 1e9)


def test_parse_reads_each_kind_of_event_in_time_order() -> None:
    text = HEADER + "\n".join(
        [
            # per-CPU buffers merge out of order: the parse sorts by time
            switch(1, 2.0, LOOPT, IDLE1),
            line(0, 1.0, KDAMOND, "irq_handler_entry", "irq=36 name=virtio1-req.0"),
            line(0, 1.5, KDAMOND, "softirq_entry", "vec=1 [action=TIMER]"),
            line(
                1,
                3.0,
                IDLE1,
                "hrtimer_expire_entry",
                "hrtimer=00000000ae1040d0 function=hrtimer_wakeup now=100003000123",
            ),
            wakeup(1, 3.0, IDLE1, 1),
            line(
                0,
                3.5,
                ("kworker/0:1", 9),
                "workqueue_execute_start",
                "work struct 0000000003cc5903: function vmstat_update",
            ),
            "garbage that is not a trace line",
            "  Web Content-812   [001] d..2.   100.004000: sched_switch: prev_comm=Web Content "
            "prev_pid=812 prev_prio=120 prev_state=R+ ==> next_comm=python3 next_pid=4242 "
            "next_prio=19",
        ]
    )
    events = parse_trace(text)
    assert [e.name for e in events] == [
        "irq_handler_entry",
        "softirq_entry",
        "sched_switch",
        "hrtimer_expire_entry",
        "sched_wakeup",
        "workqueue_execute_start",
        "sched_switch",
    ]
    irq, soft, first, timer, wake, work, last = events
    assert (irq.cpu, irq.pid, irq.comm, irq.fields) == (
        0,
        77,
        "kdamond.0",
        {"irq": "36", "name": "virtio1-req.0"},
    )
    assert irq.ts_ns == ns(1.0)
    assert soft.fields == {"name": "TIMER"}
    assert first.fields["next_pid"] == "0" and first.fields["prev_pid"] == str(LOOP)
    assert timer.fields == {"function": "hrtimer_wakeup"}
    assert wake.fields["pid"] == str(LOOP) and wake.fields["target_cpu"] == "001"
    assert work.fields == {"function": "vmstat_update"}
    # a comm with a space and a dash-separated pid
    assert (last.comm, last.pid, last.fields["prev_comm"]) == ("Web Content", 812, "Web Content")


def test_labels_tell_idle_loop_ours_kernel_threads_and_other_processes() -> None:
    ours = {5001: "zenoh rx-2"}
    assert task_label(0, "swapper/1", LOOP, ours) == "idle"
    assert task_label(LOOP, "python3", LOOP, ours) == "loop"
    assert task_label(5001, "rx-2", LOOP, ours) == "ours:zenoh rx-2"
    assert task_label(77, "kdamond.0", LOOP, ours) == "kernel_thread:kdamond.0"
    assert task_label(300, "oddname", LOOP, ours, kernel_threads={300}) == "kernel_thread:oddname"
    assert task_label(812, "pytest", LOOP, ours) == "process:pytest"
    assert verdict_class("kernel_thread:kdamond.0") == "kernel_thread"
    assert verdict_class("hypervisor") == "hypervisor"


def test_a_woken_loop_held_off_by_a_kernel_thread_names_it() -> None:
    # the loop sleeps on CPU 1 at 0 ms, due at 10 ms; kdamond runs there from 9 ms; the timer
    # fires in time at 10.0 ms, but kdamond (in the kernel, preemption none) keeps the CPU
    # until 12.6 ms, with a softirq inside it
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, IDLE1),
            switch(1, 9.0, IDLE1, KDAMOND),
            line(1, 10.0, KDAMOND, "local_timer_entry", "vector=236"),
            wakeup(1, 10.01, KDAMOND, 1),
            line(1, 10.02, KDAMOND, "local_timer_exit", "vector=236"),
            line(1, 11.0, KDAMOND, "softirq_entry", "vec=9 [action=RCU]"),
            line(1, 11.3, KDAMOND, "softirq_exit", "vec=9 [action=RCU]"),
            switch(1, 12.6, KDAMOND, LOOPT, prio=19),
            line(0, 13.0, ZENOH, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.61), LOOP)
    assert got["verdict"] == "kernel_thread:kdamond.0"
    assert got["switched_from"] == "kernel_thread:kdamond.0"
    assert got["woken_late_us"] < 20 and 2500 < got["switched_in_late_us"] < 2700
    after = got["after_wakeup"]
    assert 2200 < after["kernel_thread:kdamond.0"] < 2400  # the softirq's 0.3 ms is its own
    assert 290 < after["softirq:RCU"] < 310
    assert got["run_cpu"] == got["timer_cpu"] == 1


def test_a_timer_that_reaches_an_idle_cpu_late_with_nothing_recorded_is_the_hypervisor() -> None:
    # CPU 1 idle from 1 ms; the loop's timer is due at 10 ms and nothing at all happens on
    # CPU 1 until the interrupt at 12.5 ms: the virtual CPU was not running
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, IDLE1),
            line(0, 5.0, ZENOH, "local_timer_entry", "vector=236"),  # the other CPU ran
            line(1, 12.5, IDLE1, "local_timer_entry", "vector=236"),
            wakeup(1, 12.51, IDLE1, 1),
            line(1, 12.52, IDLE1, "local_timer_exit", "vector=236"),
            switch(1, 12.53, IDLE1, LOOPT, prio=19),
            line(0, 14.0, ZENOH, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.54), LOOP, ours={5001: "zenoh rx-2"})
    assert got["verdict"] == "hypervisor"
    assert got["silence_during"] == "idle"
    assert got["woken_late_us"] > 2400
    assert got["before_wakeup_events"] == 1  # only the late interrupt itself


def test_a_due_timer_held_back_while_a_task_ran_is_the_hypervisor_and_a_held_switch_the_task() -> (
    None
):
    # our zenoh thread is on CPU 1 when the timer is due; its interrupt comes 2 ms late
    # with nothing recorded: only the virtual CPU not running (or interrupts off that
    # long) holds a due timer back
    ours = {5001: "zenoh rx-2"}
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, ZENOH),
            line(1, 12.0, ZENOH, "local_timer_entry", "vector=236"),
            wakeup(1, 12.01, ZENOH, 1),
            line(1, 12.02, ZENOH, "local_timer_exit", "vector=236"),
            switch(1, 12.05, ZENOH, LOOPT, prio=19),
            line(0, 13.0, IDLE1, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.06), LOOP, ours=ours)
    assert got["verdict"] == "hypervisor"
    assert 1900 < got["paused_us"] < 2100
    # the timer in time, then the thread holds the CPU 2 ms before the switch (its kernel
    # code, not preemptible): that thread
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, ZENOH),
            line(1, 10.0, ZENOH, "local_timer_entry", "vector=236"),
            wakeup(1, 10.01, ZENOH, 1),
            line(1, 10.02, ZENOH, "local_timer_exit", "vector=236"),
            switch(1, 12.05, ZENOH, LOOPT, prio=19),
            line(0, 13.0, IDLE1, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.06), LOOP, ours=ours)
    assert got["verdict"] == "ours:zenoh rx-2"
    assert got["paused_us"] == 0
    assert got["switched_from"] == "ours:zenoh rx-2"


def test_an_interrupt_handler_that_holds_the_cpu_is_named() -> None:
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, IDLE1),
            line(1, 9.9, IDLE1, "irq_handler_entry", "irq=38 name=virtio2-input.0"),
            line(1, 10.2, IDLE1, "local_timer_entry", "vector=236"),
            wakeup(1, 10.21, IDLE1, 1),
            line(1, 10.22, IDLE1, "local_timer_exit", "vector=236"),
            line(1, 10.5, IDLE1, "irq_handler_exit", "irq=38 ret=handled"),
            line(1, 10.6, IDLE1, "softirq_entry", "vec=3 [action=NET_RX]"),
            line(1, 11.4, IDLE1, "softirq_exit", "vec=3 [action=NET_RX]"),
            switch(1, 11.45, IDLE1, LOOPT, prio=19),
            line(0, 12.0, ZENOH, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(11.46), LOOP)
    assert got["verdict"] == "softirq:NET_RX"
    assert got["before_wakeup"]["irq:virtio2-input.0"] > 150


def test_a_window_outside_the_trace_is_told_so() -> None:
    text = "\n".join([switch(1, 0.0, LOOPT, IDLE1), switch(1, 5.0, IDLE1, LOOPT, prio=19)])
    events = parse_trace(text)
    assert attribute(events, ns(50.0), ns(53.0), LOOP)["verdict"] == "not_in_trace"
    assert attribute([], ns(1.0), ns(2.0), LOOP)["verdict"] == "not_in_trace"


def test_a_loop_that_never_slept_is_attributed_on_its_own_cpu() -> None:
    # the cycle before overran: the loop was running at the due time, and an interrupt on its
    # CPU took part of the window
    text = "\n".join(
        [
            switch(1, 0.0, IDLE1, LOOPT, prio=19),
            line(1, 10.5, LOOPT, "irq_handler_entry", "irq=41 name=virtio3-rx"),
            line(1, 11.0, LOOPT, "irq_handler_exit", "irq=41 ret=handled"),
            switch(1, 13.0, LOOPT, IDLE1),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.0), LOOP)
    assert got["verdict"] == "loop"
    assert got["cpu"] == 1
    assert 490 < got["ran"]["irq:virtio3-rx"] < 510


def test_a_timer_interrupt_that_lasts_milliseconds_is_the_hypervisor() -> None:
    # the loop is woken in time, inside the local timer's handler; the handler then takes
    # 1.5 ms with nothing recorded (its few µs of work done, the exit to the hypervisor to
    # program the next deadline did not come back), and the loop runs after it
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, ("python", 7744)),
            line(1, 10.0, ("python", 7744), "local_timer_entry", "vector=236"),
            wakeup(1, 10.01, ("python", 7744), 1),
            line(1, 11.6, ("python", 7744), "local_timer_exit", "vector=236"),
            switch(1, 11.61, ("python", 7744), LOOPT, prio=19),
            line(0, 12.0, ZENOH, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(11.62), LOOP)
    assert got["verdict"] == "hypervisor"
    assert 1500 < got["paused_us"] < 1700
    assert got["silence_during"] == "irq:local timer"
    # the same handler at a normal length, with the other process's kernel code holding
    # the CPU after it: that process
    text = text.replace(at(11.6), at(10.05))
    got = attribute(parse_trace(text), ns(10.0), ns(11.62), LOOP)
    assert got["verdict"] == "process:python"
    assert got["paused_us"] == 0


def test_only_the_lines_near_the_windows_are_kept_and_the_span_is_the_whole_trace() -> None:
    from coachd.daemon.kernel_trace import lines_near

    lines = [HEADER] + [
        line(0, ms, ZENOH, "local_timer_entry", "vector=236") for ms in range(0, 1000, 10)
    ]
    kept, span = lines_near(lines, [(ns(200.0), ns(210.0)), (ns(600.0), ns(600.0))], 20_000_000)
    stamps = sorted(e.ts_ns for e in parse_trace(kept))
    assert stamps == [ns(ms) for ms in [*range(180, 240, 10), *range(580, 630, 10)]]
    assert span == (ns(0.0), ns(990.0))


def test_a_thread_woken_by_another_is_not_judged_by_a_timer() -> None:
    # a robot-clocked driver waits for the robot's datagram: a quiet CPU before its wake-up
    # is the robot not having sent yet, not a held-back timer
    text = "\n".join(
        [
            switch(0, 0.0, LOOPT, ("swapper/0", 0)),
            line(
                1,
                12.0,
                ("python", 900),
                "sched_wakeup",
                f"comm=python3 pid={LOOP} prio=29 target_cpu=000",
            ),
            switch(0, 12.05, ("swapper/0", 0), LOOPT, prio=29),
            line(1, 13.0, ("python", 900), "local_timer_entry", "vector=236"),
        ]
    )
    events = parse_trace(text)
    got = attribute(events, ns(10.0), ns(12.1), LOOP, ours={900: "robot"}, timer=False)
    assert got["verdict"] == "ours:robot"
    assert got["paused_us"] == 0
    assert attribute(events, ns(10.0), ns(12.1), LOOP, ours={900: "robot"})["verdict"] == (
        "hypervisor"
    )


def test_a_loop_woken_late_without_a_switch_recorded_is_judged_by_its_phases() -> None:
    # another process was on CPU 0 when the loop's timer was due at 10 ms; the interrupt
    # came 1.4 ms late and lasted 0.8 ms; the loop's switch-in is missing from the trace
    other = ("tokio-rt-worker", 334)
    text = "\n".join(
        [
            switch(0, 9.0, LOOPT, other),
            line(0, 11.4, other, "local_timer_entry", "vector=236"),
            line(
                0, 11.41, other, "sched_wakeup", f"comm=python3 pid={LOOP} prio=19 target_cpu=000"
            ),
            line(0, 12.2, other, "local_timer_exit", "vector=236"),
            line(0, 13.0, LOOPT, "local_timer_entry", "vector=236"),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.3), LOOP)
    assert got["verdict"] == "hypervisor"
    assert got["switched_from"] == "not recorded"
    assert 2100 < got["paused_us"] < 2300


def test_a_loop_current_but_silent_inside_its_sleep_is_not_its_own_work() -> None:
    # the loop is current on CPU 1 through the window and nothing is recorded for 2 ms:
    # in its sleep call (it woke late) that is no work of its own; running its cycle it is
    text = "\n".join(
        [
            switch(1, 0.0, IDLE1, LOOPT, prio=19),
            line(1, 12.0, LOOPT, "local_timer_entry", "vector=236"),
            line(1, 12.01, LOOPT, "local_timer_exit", "vector=236"),
            switch(1, 13.0, LOOPT, IDLE1),
        ]
    )
    events = parse_trace(text)
    assert attribute(events, ns(10.0), ns(12.5), LOOP, asleep=True)["verdict"] == "hypervisor"
    assert attribute(events, ns(10.0), ns(12.5), LOOP)["verdict"] == "loop"


def test_a_loop_switched_in_on_time_that_then_does_not_run_is_the_hypervisor() -> None:
    # woken and switched in at the due time; nothing at all is recorded on its CPU for
    # 2.2 ms while it should spin 0.2 ms to its deadline; a cycle of its own that long is
    # told by the loop's own stamps (an overrun), not here
    other = ("python", 7744)
    text = "\n".join(
        [
            switch(1, 0.0, LOOPT, other),
            line(1, 10.0, other, "local_timer_entry", "vector=236"),
            wakeup(1, 10.002, other, 1),
            line(1, 10.01, other, "local_timer_exit", "vector=236"),
            switch(1, 10.012, other, LOOPT, prio=19),
            line(1, 12.25, LOOPT, "local_timer_entry", "vector=236"),
            line(1, 12.26, LOOPT, "local_timer_exit", "vector=236"),
            switch(1, 13.0, LOOPT, other),
        ]
    )
    got = attribute(parse_trace(text), ns(10.0), ns(12.4), LOOP)
    assert got["verdict"] == "hypervisor"
    assert got["after_switch_in"] == {"irq:local timer": 10.0, "loop": 140.0}


def test_a_periodic_thread_that_did_not_run_for_a_while_is_found_and_told() -> None:
    from coachd.daemon.kernel_trace import run_gaps

    robot = ("python", 900)
    other = ("python", 7744)
    # the robot runs every 2 ms; then, switched in at 4 ms, its CPU records nothing for
    # 100 ms (not even a tick): the virtual CPU was not running
    text = "\n".join(
        [
            switch(1, 0.0, other, robot, prio=19),
            switch(1, 0.1, robot, other),
            switch(1, 2.0, other, robot, prio=19),
            switch(1, 2.1, robot, other),
            switch(1, 4.0, other, robot, prio=19),
            line(1, 104.0, robot, "local_timer_entry", "vector=236"),
            line(1, 104.01, robot, "local_timer_exit", "vector=236"),
            switch(1, 104.1, robot, other),
            switch(1, 106.0, other, robot, prio=19),
            switch(1, 106.1, robot, other),
            switch(1, 108.0, other, robot, prio=19),
            switch(1, 108.1, robot, other),
            switch(1, 110.0, other, robot, prio=19),
            line(0, 111.0, ZENOH, "local_timer_entry", "vector=236"),
        ]
    )
    events = parse_trace(text)
    gaps = run_gaps(events, 900, 4_000_000)
    assert gaps == [(ns(4.0), ns(106.0))]
    # within its periodic run (regular periods before and after) or not: left out
    assert run_gaps(events, 900, 4_000_000, steady=2) == [(ns(4.0), ns(106.0))]
    assert run_gaps(events, 900, 4_000_000, steady=3) == []  # only 2 periods before it
    got = attribute(events, gaps[0][0] + 2_000_000, gaps[0][1], 900)
    assert got["verdict"] == "hypervisor"


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs two CPUs")
def test_the_loop_gets_its_cpu_and_the_other_threads_the_rest_until_restored() -> None:
    from coachd.daemon.realtime import CpuIsolation

    before = os.sched_getaffinity(0)
    started, done = threading.Event(), threading.Event()

    def helper() -> None:  # another thread of the process, as the planner's
        started.set()
        done.wait(10)

    t = threading.Thread(target=helper)
    t.start()
    started.wait(10)
    iso = CpuIsolation()
    try:
        notes = iso.isolate(1, system=False)
        assert os.sched_getaffinity(0) == {1}
        assert 1 not in os.sched_getaffinity(t.native_id)
        assert "loop thread pinned to CPU 1" in notes[0]
    finally:
        iso.restore()
        done.set()
        t.join()
    assert os.sched_getaffinity(0) == before
    assert "needs one of CPUs" in CpuIsolation().isolate(64, system=False)[0]
