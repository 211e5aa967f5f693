"""The control cycle and the roll-out state machine (docs/daemon.md "The cycle").

One :meth:`DaemonCore.cycle`, in this order:

0. planning in the slack: before a self-clocked cycle sleeps to its
   deadline (a robot-clocked one blocks for its packet), the bus link takes
   a parameter set that arrived (``on_slack``) and it is planned in small
   units of work until shortly before the deadline
   (:mod:`coachd.daemon.planner`) — never inside the cycle's budget;
1. read the robot state (self-clocked drivers: after pacing to the deadline);
2. apply what the operator or the learner queued (command, planning outcome) —
   the bus link polls its inboxes here, so whatever arrived during the
   pacing sleep is used in this very cycle; a finished plan is swapped in;
3. executor: interpolate the plan at this cycle's plan time → joint target;
4. Ruckig: jerk-limited step toward the target (or toward standstill);
5. safety gate: clamp, or latch FAULT — and then the step the gate refused
   is replaced by one stop step from the same state, so a fault cycle moves
   the command by one bounded step like any other;
6. write the command to the driver;
7. at each of the primitive's sample instants, record the sample into the
   preallocated roll-out record (the learner sees the task's sampling,
   whatever the control rate).

States: DISARMED → ARMED → MOVING_TO_START → EXECUTING → SETTLING → ARMED,
FAULT from everywhere, left only by :meth:`rearm`. Operator calls only queue
a request; the cycle applies it at its boundary, so they are safe to call
between cycles from the same thread (the bus layer polls and calls them).
"""

from __future__ import annotations

import gc
import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.daemon.executor import Executor
from coachd.daemon.motion_filter import MotionFilter
from coachd.daemon.numeric import (
    FILTER_ERROR,
    FINISHED,
    KERNELS,
    VERDICT_SHIFT,
    Mode,
    numeric_cycle,
)
from coachd.daemon.realtime import (
    CpuIsolation,
    CpuLatencyHold,
    current_realtime_priority,
    enable_realtime,
    kernel_preemption,
    restore_normal_scheduling,
)
from coachd.daemon.record import RolloutRecord
from coachd.daemon.timing import (
    PLANNED,
    SWAPPED,
    CycleStats,
    Pacer,
    StealMonitor,
    TimingSummary,
    current_cpu,
)
from coachd.drivers.base import Clocking, Driver, JointState, Lifecycle, LifecycleError
from coachd.errors import CoachdError
from coachd.safety.gate import SafetyGate
from coachd.safety.limits import PreviewRejected, SafetyEvent, SafetyRule
from coachd.validation import check_positive

log = logging.getLogger("coachd.daemon")
FloatArray = NDArray[np.float64]
PLANNERS = ("thread", "slack")
# Mode as plain ints for the per-cycle call (an IntEnum member costs a lookup and a conversion)
_EXECUTE, _HOLD, _START, _NO_TARGET = (
    int(Mode.EXECUTE),
    int(Mode.HOLD),
    int(Mode.START),
    int(Mode.NO_TARGET),
)


class Phase(StrEnum):
    DISARMED = "disarmed"
    ARMED = "armed"
    MOVING_TO_START = "moving_to_start"
    EXECUTING = "executing"
    SETTLING = "settling"
    FAULT = "fault"


@dataclass(frozen=True)
class LoopConfig:
    period: float
    pace: bool = True  # False: run as fast as possible (tests, faster-than-real-time sim)
    spin: float = 200e-6  # sleep until this long before the deadline, then spin
    max_consecutive_misses: int = 5
    settle_time: float = 0.2  # s of holding the final target after the primitive ends
    start_tolerance: float = 1e-3  # rad: at the start pose when Ruckig has finished
    realtime_priority: int | None = None
    lock_memory: bool = False
    isolate_cpu: int | None = None  # the loop's own CPU (CpuIsolation), or None: not pinned
    late_threshold: float = 100e-6
    plan_reserve: float = 250e-6  # s before the sleep's end that planning stops
    kernel: str = "compiled"  # steps 3–5 in one compiled call, or "reference" (Python)
    # where the compiled planner runs (the reference plans in the slack): its own thread, or
    # the loop's slack
    planner: str = "thread"

    def __post_init__(self) -> None:
        check_positive("period", self.period)
        if self.kernel not in KERNELS:
            raise CoachdError(f"loop.kernel must be one of {KERNELS}, got {self.kernel!r}")
        if self.planner not in PLANNERS:
            raise CoachdError(f"loop.planner must be one of {PLANNERS}, got {self.planner!r}")
        check_positive("settle_time", self.settle_time, allow_zero=True)
        if self.max_consecutive_misses < 1:
            raise CoachdError("max_consecutive_misses must be >= 1")


class DaemonCore:
    def __init__(
        self,
        driver: Driver,
        executor: Executor,
        motion_filter: MotionFilter,
        gate: SafetyGate,
        config: LoopConfig,
        on_rollout: Callable[[RolloutRecord], None] | None = None,
    ):
        self.driver = driver
        self.executor = executor
        self.filter = motion_filter
        self.gate = gate
        self.config = config
        self.on_rollout = on_rollout
        # called each cycle after the robot state is read, before requests are applied
        self.on_cycle_start: Callable[[], None] | None = None
        # called before each cycle's slack planning (the bus link takes parameter sets there:
        # decoding one is no cycle's work, and its planning starts in that same slack)
        self.on_slack: Callable[[], None] | None = None
        # a simulated scene reset at each roll-out's first cycle (the ball of ball-in-a-cup
        # steadied, as a person does between tries); None for every real arm
        self._scene_reset: Callable[[], None] | None = getattr(driver, "begin_rollout", None)
        n = driver.n_joints
        self.state = JointState.zeros(n)
        self.phase = Phase.DISARMED
        self.stats = CycleStats(config.period, late_threshold=config.late_threshold)
        self.pacer = Pacer(config.period, config.spin, config.pace)
        self.command = np.zeros(n)
        self._hold = np.zeros(n)
        self._start = np.zeros(n)
        settle_samples = round(config.settle_time / executor.primitive.dt)
        self._settle_samples = settle_samples
        capacity = executor.primitive.n_samples + settle_samples + 1
        # two records, used in turn: the one just completed stays valid for a roll-out
        self._records = [RolloutRecord(0, capacity, n, executor.kin.n_task) for _ in range(2)]
        self._record = self._records[0]
        self.rollouts = 0
        self._rec_next = 0  # the next plan sample to record
        self._rec_cycle = 0  # cycles since the roll-out began executing
        self._events_from = 0  # the gate log's sequence number when the roll-out began
        self._reserve_ns = round(config.plan_reserve * 1e9)
        self._cycle_start_ns = 0
        self._cycle_end_ns = 0
        self._latency = CpuLatencyHold()
        self._isolation = CpuIsolation()
        self.steal: StealMonitor | None = None  # the hypervisor's steal, while paced
        self._starved = 0  # cycles in a row with no slack for planning
        self._requests: deque[str] = deque(maxlen=8)
        self._stop_requested = False  # applied ahead of every queued request
        self._stopping = False
        self._abort = False
        self._started = False
        self.refusal: str | None = None  # why the last request was refused
        self.refusals = 0  # requests refused or ignored so far (each one is told on the bus)
        self._stamps = np.zeros(5, dtype=np.int64)  # end of read, executor, filter, gate, write
        # steps 3–5 (interpolate, filter, gate, clamp): one compiled call, or the reference
        self.numeric = numeric_cycle(
            config.kernel,
            executor,
            motion_filter,
            gate,
            self.state.q,
            self.command,
            self._hold,
            self._start,
            self._stamps,
        )
        executor.on_swap = self.numeric.plan_changed
        if config.kernel == "compiled":  # plans by the compiled planner too (the same numbers)
            why = executor.planner.compiled_unsupported()
            if why is None:
                executor.planner.use_compiled(threaded=config.planner == "thread")
            else:
                log.info("planning with the Python planner: %s", why)
        self.time = 0.0
        self.execution_start = 0.0  # robot time the current (or last) roll-out began executing

    # -- operator API (queued, applied at the next cycle boundary) -------------

    def arm(self) -> None:
        self._queue("arm")

    def disarm(self) -> None:
        self._queue("disarm")

    def start_rollout(self) -> None:
        self._queue("start")

    def stop(self) -> None:
        # not queued: a full request queue drops its oldest, and a stop may never be dropped
        self._stop_requested = True

    def estop(self) -> None:
        self.gate.fault(self.time, SafetyRule.OPERATOR, "operator e-stop")

    def rearm(self) -> None:
        self._queue("rearm")

    def _queue(self, request: str) -> None:
        self._requests.append(request)

    def submit_policy(self, weights: ArrayLike, version: int) -> None:
        """Plan and preview a parameter set in the loop's slack (never inside a cycle).

        The outcome — accepted, superseded, or refused with the preview's
        reason — is queued in ``self.executor.planner.outcomes``; a refused
        one never moves the robot. While executing it is a correction of the
        remaining horizon.
        """
        self.executor.load(weights, version, executing=self.phase is Phase.EXECUTING)
        if not self.config.pace:  # faster than real time: no deadline, no slack to wait for
            self.executor.planner.work(None)

    def load_policy(self, weights: ArrayLike, version: int) -> None:
        """Plan and preview a parameter set now (tests, tools; not from the running loop).

        Raises :class:`~coachd.safety.limits.PreviewRejected` with the reason
        if it fails, before it can move the robot. While executing, the
        correction takes over from the next sample.
        """
        planner = self.executor.planner
        if self.phase is Phase.EXECUTING:
            base = planner.ready or self.executor.plan
            planner.submit(weights, version, base, self.executor.index)
        else:
            planner.submit(weights, version, None, -1)
        planner.work(None)
        outcome = planner.outcomes.pop()
        if not outcome.accepted:
            raise PreviewRejected(outcome.reason, list(outcome.events))

    # -- running ------------------------------------------------------------------

    def start(self) -> list[str]:
        """Connect the driver and prepare the loop (outside real time).

        The slow steps (memory locking, a full collection) come before the first read:
        a robot-clocked driver answers every message from then on, and a robot already
        sending (FRI in MONITORING_WAIT) would otherwise lose its replies meanwhile.
        """
        if self.driver.lifecycle is Lifecycle.UNCONFIGURED:
            self.driver.configure()  # threads a driver starts here stay normal-priority
        notes = enable_realtime(self.config.realtime_priority, self.config.lock_memory)
        prio = current_realtime_priority()
        if prio is not None:  # the planner's thread: below the loop (never preempts it)
            self.executor.planner.set_thread_priority(max(prio - 1, 1))
        if self.config.pace:
            notes.append(self._latency.hold(0))
            self.steal = StealMonitor()  # its thread runs at normal priority, never the GIL
            notes.append(f"hypervisor steal: {self.steal.description}")
            notes.append(kernel_preemption())
            if self.config.isolate_cpu is not None:  # after the sampler's thread exists
                notes.extend(self._isolation.isolate(self.config.isolate_cpu))
        gc.collect()
        gc.freeze()  # everything allocated so far is never scanned again
        gc.disable()
        self.driver.read(self.state)
        self.filter.reset(self.state.q)
        self.command[:] = self.state.q
        self.gate.reset(self.state.q, self.state.t)
        self.pacer.start()
        self._cycle_end_ns = time.perf_counter_ns()
        self._started = True
        return notes

    def close(self) -> None:
        if self.steal is not None:
            self.steal.stop()  # its samples stay for the timing summary
        gc.enable()
        gc.unfreeze()
        self._latency.release()
        self._isolation.restore()
        restore_normal_scheduling()
        self.driver.shutdown()

    def run(self, cycles: int | None = None, until: Callable[[], bool] | None = None) -> None:
        if not self._started:
            self.start()
        i = 0
        while (cycles is None or i < cycles) and not (until is not None and until()):
            self.cycle()
            i += 1

    def timing(self) -> TimingSummary:
        return self.stats.summary(self.steal)

    @property
    def last_record(self) -> RolloutRecord | None:
        other = self._records[1] if self._record is self._records[0] else self._records[0]
        return other if self.rollouts else None

    @property
    def settled(self) -> bool:
        """No queued request and no stop ramp in progress.

        In FAULT: the driver no longer commands anything — the loop's ramp ended at
        standstill and deactivated it, or the fault itself did (the robot is gone) and
        the driver has finished its own brake. Nothing a further cycle could change.
        """
        if self.phase is Phase.FAULT:
            return self.driver.lifecycle is not Lifecycle.ACTIVE and not self.driver.braking
        return not self._requests and not self._stopping and not self._stop_requested

    @property
    def events(self) -> list[SafetyEvent]:
        return self.gate.events

    def _plan_in_slack(self) -> int:
        """(0) Planning in the time this cycle would otherwise sleep or block."""
        planner = self.executor.planner
        if not self.config.pace:
            if self.on_slack is not None:
                self.on_slack()
            if not planner.busy:
                return 0
            planner.work(None)
            return PLANNED
        if self.driver.clocking is Clocking.SELF:
            until = self.pacer.deadline - self.pacer.spin_ns - self._reserve_ns
        else:  # the robot's next packet is due one period after the last one
            until = self._cycle_start_ns + self.pacer.period_ns - self._reserve_ns
        # a loop with no slack at all still takes policies and plans: every 4th such cycle
        # (one unit of planning, ≤ ~0.1 ms), or a policy would never arrive on an overloaded
        # machine; with slack, a policy's decoding never eats into the next cycle
        no_slack = time.perf_counter_ns() >= until
        self._starved += no_slack
        if self.on_slack is not None and (not no_slack or self._starved >= 4):
            self.on_slack()
        if not planner.busy:
            if self._starved >= 4:
                self._starved = 0
            return 0
        planner.work(until, at_least=1 if self._starved >= 4 else 0)
        if self._starved >= 4:
            self._starved = 0
        return PLANNED

    def cycle(self) -> None:
        clock = time.perf_counter_ns
        between = clock() - self._cycle_end_ns  # since the last cycle: publishing, bus I/O
        flags = self._plan_in_slack()
        swaps = self.executor.swaps
        self_clocked = self.driver.clocking is Clocking.SELF
        lateness = self.pacer.wait() if self_clocked else 0
        stamps = self._stamps
        stamps.fill(0)
        drv = self.driver
        if self_clocked:
            t0 = clock()
            drv.read(self.state)  # (1)
        else:
            drv.read(self.state)  # (1) robot-clocked drivers block here: the clock starts
            t0 = clock()  # when the packet is in (the robot's deadline is counted from it)
        self._cycle_start_ns = t0
        self.time = self.state.t
        stamps[0] = clock()

        self.executor.planner.collect()  # a plan its thread finished: swapped in this cycle
        if self.on_cycle_start is not None:  # the bus link: apply what arrived, now
            self.on_cycle_start()
        if drv.health.faults and self.phase is not Phase.FAULT:
            # the first fault is the cause (a protective stop before the script it ended)
            faults = drv.health.faults
            f = faults[0]
            more = (
                f" (then {len(faults) - 1} more: "
                + "; ".join(f"{g.kind.value}: {g.message}" for g in faults[1:])
                + ")"
                if len(faults) > 1
                else ""
            )
            self.gate.fault(self.time, SafetyRule.DRIVER, f"{f.kind.value}: {f.message}{more}")
        if self.gate.latched is not None and self.phase is not Phase.FAULT:
            self._enter_fault()
        self._apply_request()  # (2)

        phase = self.phase
        executing = phase is Phase.EXECUTING
        active = drv.lifecycle is Lifecycle.ACTIVE
        plan_time = 0.0
        if executing:
            self.gate.target_refreshed(self.time)
            if active:
                plan_time = self.executor.advance()  # (3) is the numeric cycle's first step
            else:  # nothing is commanded: only keep the roll-out's clock
                self.executor.step()
        stamps[1] = clock()

        if active:
            if executing:
                mode = _EXECUTE
            elif phase is Phase.ARMED or phase is Phase.SETTLING:
                mode = _HOLD
            elif phase is Phase.MOVING_TO_START:
                mode = _START
            else:
                mode = _NO_TARGET
            in_fault = phase is Phase.FAULT
            # (3)–(5): interpolate, Ruckig, the safety gate, the clamp — one call
            r = self.numeric.step(mode, self.time, plan_time, self._stopping, in_fault)
            if (r & FILTER_ERROR or (r >> VERDICT_SHIFT) & 3 == 2) and not in_fault:
                self._enter_fault()  # the kernel already replaced the refused step by a stop
            drv.write(self.command)  # (6): the robot-clocked reply goes out here
            stamps[4] = clock()
            if executing:  # bookkeeping, after the reply
                self.executor.reached(self.numeric.sample)
            finished = bool(r & FINISHED)
            if phase in (Phase.EXECUTING, Phase.SETTLING):
                self._record_due(lateness)  # (7)
            self._advance(finished)
        else:
            idle = getattr(drv, "advance", None)
            if idle is not None:  # a simulated plant keeps time, CAN motors are polled
                idle()
        if self._abort:  # a fault or a stop ended the roll-out during this cycle
            self._abort = False
            self._finish_rollout(completed=False)
        work = clock() - t0
        pacer = self.pacer
        woke_late, gil_wait, wake_cpu = pacer.woke_late_ns, pacer.gil_wait_ns, pacer.wake_cpu
        if not self_clocked:  # robot-clocked: how long the robot waited, packet in → reply out
            # from when its datagram was there for a waiting daemon (a driver that has the
            # kernel's arrival stamp: FRI), which waking the daemon may have left well behind;
            # one queued behind the cycle before counts from the read (that cycle's overrun
            # is its own miss, counted once). Read after the reply: the driver stamps then.
            ready = getattr(drv, "ready_ns", 0) or t0
            self._cycle_start_ns = ready  # the robot's next datagram: one period after
            lateness = int(stamps[4] - ready) if stamps[4] else 0
            # after the receive: the kernel woke the daemon late, then it waited for the GIL
            woke_late = getattr(drv, "woke_late_ns", 0)
            gil_wait = getattr(drv, "gil_wait_ns", 0)
            # a late one: the CPU whose steal time to look at (the pacer does not run here)
            wake_cpu = current_cpu() if lateness >= pacer.period_ns // 2 and current_cpu else -1
        if self.executor.swaps != swaps:
            flags |= SWAPPED
        self.stats.record(lateness, work, t0, stamps, flags, woke_late, gil_wait, between, wake_cpu)
        if self.stats.consecutive_misses >= self.config.max_consecutive_misses:
            self.gate.fault(
                self.time,
                SafetyRule.DEADLINE,
                f"{self.stats.consecutive_misses} consecutive missed deadlines",
            )
            self.stats.consecutive_misses = 0
        self._cycle_end_ns = clock()

    # -- state machine --------------------------------------------------------------

    def _advance(self, filter_finished: bool) -> None:
        phase = self.phase
        if phase is Phase.MOVING_TO_START:
            if (
                filter_finished
                and np.max(np.abs(self.filter.position - self._start))
                <= self.config.start_tolerance
            ):
                self._begin_execution()
        elif phase is Phase.EXECUTING:
            if self.executor.done:
                self._hold[:] = self.executor.q_target
                self.phase = Phase.SETTLING
        elif phase is Phase.SETTLING:
            n = self.executor.plan.n
            if self._rec_next >= n + self._settle_samples or self._record.full:
                self._finish_rollout(completed=True)
                self._hold[:] = self.filter.position
                self.phase = Phase.ARMED
        elif phase is Phase.FAULT and filter_finished and self._stopping:
            # at standstill: stop commanding; the robot holds on its own
            self.driver.deactivate()
        elif phase is Phase.ARMED and self._stopping and filter_finished:
            self._stopping = False
            self._hold[:] = self.filter.position

    def _apply_request(self) -> None:
        if self._stop_requested:
            self._stop_requested = False
            req = "stop"
        elif not self._requests:
            return
        else:
            req = self._requests.popleft()  # one per cycle, in the order given
        phase = self.phase
        drv = self.driver
        if req == "arm" and phase is Phase.DISARMED:
            try:
                drv.activate()
            except LifecycleError as exc:  # e.g. the robot is not ready to be commanded
                self.refusal = str(exc)
                self.refusals += 1
                log.warning("arm refused: %s", exc)
                return
            self.refusal = None
            self.filter.reset(self.state.q, self.state.qd)
            self._hold[:] = self.state.q
            self.gate.reset(self.state.q, self.time)
            self.phase = Phase.ARMED
        elif req == "disarm" and phase is Phase.ARMED and not self._stopping:
            drv.deactivate()
            self.phase = Phase.DISARMED
        elif req == "start" and phase is Phase.ARMED and not self._stopping:
            self._start[:] = self.executor.start_pose()
            self.phase = Phase.MOVING_TO_START
        elif req == "stop" and phase in (Phase.MOVING_TO_START, Phase.EXECUTING, Phase.SETTLING):
            self._abort = phase is not Phase.MOVING_TO_START
            self._stopping = True
            self.phase = Phase.ARMED
        elif req == "rearm" and phase is Phase.FAULT:
            drv.deactivate()
            drv.clear_faults()
            self.gate.rearm()
            self._stopping = False
            self.phase = Phase.DISARMED  # a re-arm never moves the robot by itself
            log.info("re-armed: DISARMED")
        else:  # a person's command: rare, and its formatting is worth telling them why
            self.refusal = f"{req} ignored in state {phase.value}"
            self.refusals += 1
            log.warning("command %r ignored in state %s", req, phase.value)

    def _begin_execution(self) -> None:
        if self._scene_reset is not None:
            self._scene_reset()
        self.executor.start()
        self.execution_start = self.time
        self._record.reset(self.rollouts)
        self._rec_next = 0
        self._rec_cycle = 0
        self._events_from = self.gate.log.total
        self.phase = Phase.EXECUTING
        self.gate.target_refreshed(self.time)

    def _enter_fault(self) -> None:
        if self.phase in (Phase.EXECUTING, Phase.SETTLING):
            self._abort = True
        self.phase = Phase.FAULT
        self._stopping = True
        log.error("FAULT: %s", self.gate.latched.detail if self.gate.latched else "driver")

    def _finish_rollout(self, *, completed: bool) -> None:
        rec = self._record
        rec.completed = completed
        rec.events = self.gate.log.since(self._events_from) if rec.n else []
        self.rollouts += 1
        self._record = self._records[self.rollouts % 2]
        if self.on_rollout is not None:
            self.on_rollout(rec)

    def _record_due(self, lateness: int) -> None:
        """Record a sample when this cycle reaches the next of the primitive's sample instants."""
        k = self._rec_cycle
        self._rec_cycle = k + 1
        plan = self.executor.plan
        j = self._rec_next
        if k * self.config.period < j * plan.dt - 1e-9:
            return
        self._rec_next = j + 1
        rec = self._record
        i = rec.n
        if i >= rec.capacity:
            return
        s = min(j, plan.n - 1)  # settling samples hold the last one
        rec.t[i] = self.time
        rec.phase[i] = s / max(plan.n - 1, 1)
        rec.q[i] = self.state.q
        rec.qd[i] = self.state.qd
        rec.q_target[i] = plan.q[s]
        rec.q_command[i] = self.command
        rec.qd_command[i] = self.filter.velocity
        rec.qdd_command[i] = self.filter.acceleration
        rec.x_task[i] = plan.x[s]
        rec.version[i] = plan.version[s]
        rec.lateness_ns[i] = lateness
        rec.settling[i] = j >= plan.n
        rec.n = i + 1
