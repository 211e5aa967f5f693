"""The daemon's side of the bus, driven by the control loop itself (no threads).

Per cycle: :meth:`BusLink.poll` right after the robot state is read
(``DaemonCore.on_cycle_start``: commands, planning outcomes and the
learner's liveliness, all from RingChannels with ``try_recv``; whatever
arrived during the pacing sleep is applied in this cycle),
:meth:`BusLink.poll_policies` in the slack before it (``DaemonCore.on_slack``:
a parameter set is decoded there, not in a cycle, and its planning starts
in that same slack rather than one after the next cycle), and
:meth:`BusLink.publish` after the cycle (state every ``state_every``
cycles, events on transitions, the roll-out record when one ended, policy
acks). State is best effort and never blocks; what must arrive goes through
the :class:`~coachd.daemon.outbox.Outbox` (encoded here, published from a
thread), so a slow or stopped subscriber never delays a cycle.

Stop and e-stop have their own inbox (:class:`~coachd.bus.session.StopLatch`,
on their own key), read first in every cycle: no flood on another key, and
no number of queued commands, can delay or drop them. (The bus e-stop is a
convenience: the robot's hardware e-stop is the primary stop.)

A policy version is validated by the decoder (shape, finiteness), must be
newer than the last one from the same learner, and is planned and previewed
over its whole horizon — in the loop's slack, never inside a cycle — before
the executor may use it; it is acknowledged when planning finished, a
refused one with the reason. Of several versions that arrived only the
newest is kept, and at most one is taken per ``PREVIEW_INTERVAL`` (a flood
of valid policies costs the loop no more than one learner at its fastest) —
the others are answered as superseded (so is one whose planning a newer
version interrupted). A sender's sequence number is recorded only once its
policy was accepted, so a forged one cannot make the genuine ones look like
replays. Refusal events are rate-limited.

If the learner's liveliness token goes, the roll-out in progress finishes
with the parameters already checked (it needs no learner to stay safe), no
new one starts, and the daemon holds and says so.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from coachd.bus.messages import (
    Command,
    Event,
    Observation,
    Policy,
    PolicyAck,
    Rollout,
    State,
    rollout_from_record,
)
from coachd.bus.session import Bus, RateLimit
from coachd.daemon.core import DaemonCore, Phase
from coachd.daemon.outbox import Outbox
from coachd.daemon.record import RolloutRecord
from coachd.errors import CoachdError

log = logging.getLogger("coachd.daemon.bus")

COMMAND_RATE, COMMAND_BURST = 10.0, 5.0  # per sender: commands/s sustained, at once
# all senders together: the sender field is the message's claim, so a flood under many
# made-up senders is bounded here (stop and e-stop have their own key and no limit)
COMMANDS_TOTAL_RATE, COMMANDS_TOTAL_BURST = 30.0, 10.0
PREVIEW_INTERVAL = 0.005  # s between policy previews (the learner corrects at most this often)
MAX_SUPERSEDED_ACKS = 4  # per cycle; beyond, superseded versions are only counted
REFUSAL_EVENT_INTERVAL = 1.0  # s: at most one policy_rejected event (with a count) per interval

_OPERATOR = {
    "arm": DaemonCore.arm,
    "disarm": DaemonCore.disarm,
    "start": DaemonCore.start_rollout,
    "stop": DaemonCore.stop,
    "estop": DaemonCore.estop,
    "rearm": DaemonCore.rearm,
}


class BusLink:
    def __init__(
        self,
        bus: Bus,
        core: DaemonCore,
        *,
        state_rate: float = 100.0,
        auto: bool = False,
        timing_capacity: int = 1 << 16,
    ):
        self.bus = bus
        self.outbox = Outbox(bus)  # what must arrive, published off the loop's thread
        self.core = core
        self.auto = auto  # start a roll-out whenever the learner queued a new plan
        period = core.config.period
        self.state_every = max(1, round(1.0 / (state_rate * period)))
        self._stops = bus.stop_latch()  # first: nothing may delay a stop
        self._estops_seen = 0
        self._stops_seen = 0
        self._commands = bus.inbox(Command, capacity=32)
        self._command_rate = RateLimit(COMMAND_RATE, COMMAND_BURST)
        self._commands_total = RateLimit(COMMANDS_TOTAL_RATE, COMMANDS_TOTAL_BURST)
        self._policies = bus.inbox(Policy, capacity=64, record_seq=False)
        # per sender, the newest version not yet previewed (one sender never supersedes
        # another's); previewed in turn, oldest sender first
        self._pending: dict[str, Policy] = {}
        self._next_preview = 0.0
        self.superseded = 0
        self._refusals_unreported = 0
        self._next_refusal_event = 0.0
        self._learners = bus.presence("learner")
        # a simulated scene's motion capture (ball-in-a-cup): its frames go out as a lab's
        # tracker sends them, best effort like the state
        self._tracker = getattr(core.driver, "tracker", None)
        kinds: tuple[type, ...] = (State, Event, PolicyAck, Rollout)
        if self._tracker is not None:
            kinds += (Observation,)
        for cls in kinds:  # declared now, not in the first cycle
            bus.publisher(cls)
        self._last_version: dict[str, int] = {}
        self._planning: dict[int, Policy] = {}  # version → the policy being planned
        self._plan_pending = False
        self._deferred: Policy | None = None  # a plan that arrived during a roll-out
        self._armed_once = False
        self._acks: list[PolicyAck] = []
        self._finished: list[RolloutRecord] = []
        self._phase = core.phase
        self._refusals = 0
        self._rejected_seen = 0
        self.learner_alive = False
        self._count = 0
        # per-iteration cost of poll + publish, preallocated (bench: bus I/O per cycle)
        self.io_ns = np.zeros(timing_capacity, dtype=np.int64)
        self.io_count = 0
        # per correction taken: its sender's put → this loop taking it (the bus's delivery
        # plus the wait for the next cycle's poll), µs (bench: where advice latency goes)
        self.taken_us = np.zeros(4096)
        self.taken_count = 0
        self._t_poll = 0
        self._t_slack = 0
        core.on_rollout = self._on_rollout
        core.on_slack = self.poll_policies

    # -- before the cycle ---------------------------------------------------------

    def poll(self) -> None:
        t0 = time.perf_counter_ns()
        core = self.core
        stops = self._stops
        if stops.estops != self._estops_seen:  # ahead of everything else, every cycle
            self._estops_seen = stops.estops
            core.estop()
        if stops.stops != self._stops_seen:
            self._stops_seen = stops.stops
            core.stop()
        if self._learners.poll():
            alive = self._learners.alive
            if alive != self.learner_alive:
                self.learner_alive = alive
                if alive:
                    self._event("learner_back", "a learner is connected")
                else:
                    self._event(
                        "learner_lost",
                        "no learner: the running roll-out finishes on checked parameters, "
                        "then the daemon holds",
                    )
        for cmd in self._commands.poll(8):
            action = _OPERATOR.get(cmd.name)
            if action is not None and not (
                self._command_rate.allow(cmd.sender) and self._commands_total.allow("")
            ):
                continue  # a flood of commands must not push the operator's out of the queue
            if action is not None:  # guidance_on/off are the learner's
                log.info("command %s from %s", cmd.name, cmd.sender)
                action(core)
        self._take_outcomes()
        if (
            self.auto
            and self._plan_pending
            and self.learner_alive
            and core.phase is Phase.ARMED
            and core.settled
        ):
            self._plan_pending = False
            core.start_rollout()
        if core.phase is not Phase.DISARMED:
            self._armed_once = True
        elif self.auto and not self._armed_once and core.settled and self._count % 100 == 0:
            core.arm()  # only until it first worked: after a fault, re-arming is the operator's
        self._t_poll = time.perf_counter_ns() - t0

    def poll_policies(self) -> None:
        """In the slack before a cycle: take the newest parameter set to plan."""
        t0 = time.perf_counter_ns()
        core = self.core
        policies = self._policies.poll(64)
        if policies:
            self._supersede(policies)
        now = time.monotonic()
        if (self._pending and now >= self._next_preview) or (
            self._deferred is not None and core.phase is Phase.ARMED
        ):
            if self._pending:
                self._next_preview = now + PREVIEW_INTERVAL
            self._take_policy()
        self._t_slack = time.perf_counter_ns() - t0

    def _supersede(self, policies: list[Policy]) -> None:
        """Keep each sender's newest; answer (a few of) the others as superseded."""
        acked = 0
        pending = self._pending
        for p in policies:
            older = pending.pop(p.sender, None)  # re-inserted last: senders take turns
            pending[p.sender] = p
            if older is None:
                continue
            self.superseded += 1
            if acked < MAX_SUPERSEDED_ACKS:
                acked += 1
                self._acks.append(
                    PolicyAck(
                        version=older.version,
                        accepted=False,
                        refusal="superseded",
                        reason=f"superseded by {p.version}",
                    )
                )

    def _take_policy(self) -> None:
        deferred = self._deferred
        if self._pending:
            newest = self._pending.pop(next(iter(self._pending)))
            if deferred is not None and deferred.sender == newest.sender:
                self.superseded += 1
                self._acks.append(
                    PolicyAck(
                        version=deferred.version,
                        accepted=False,
                        refusal="superseded",
                        reason=f"superseded by {newest.version}",
                    )
                )
                self._deferred = None
        else:
            newest, self._deferred = deferred, None  # the plan that waited for the end
        if newest is None:
            return
        last = self._last_version.get(newest.sender, 0)
        if newest.version <= last:
            self._refuse(newest, "stale", f"version {newest.version} is not newer than {last}")
            return
        running = self.core.phase in (Phase.MOVING_TO_START, Phase.EXECUTING, Phase.SETTLING)
        if not newest.correction and running:
            self._deferred = newest  # a plan for the next roll-out: load it once this one ends
            return
        if newest.correction and self.core.phase is not Phase.EXECUTING:
            self._refuse(
                newest,
                "not_executing",
                f"a correction needs an executing roll-out ({self.core.phase})",
            )
            return
        if newest.correction:
            self.taken_us[self.taken_count % self.taken_us.size] = (
                time.time() - newest.stamp
            ) * 1e6
            self.taken_count += 1
        try:
            self.core.submit_policy(newest.weights, newest.version)
        except CoachdError as exc:  # ParameterError
            self._refuse(newest, "unsafe", str(exc))
            return
        self._planning[newest.version] = newest
        self._take_outcomes()  # planned at once when the loop is not paced

    def _take_outcomes(self) -> None:
        """Acknowledge what planning finished since the last cycle."""
        outcomes = self.core.executor.planner.outcomes
        while outcomes:
            out = outcomes.popleft()
            policy = self._planning.pop(out.version, None)
            if out.accepted:
                if policy is not None:
                    # only now, once it passed the preview: a refused (or forged) policy
                    # records neither its sequence number nor its version
                    self._policies.accept(policy)
                    self._last_version[policy.sender] = policy.version
                if policy is None or not policy.correction:
                    self._plan_pending = True
                self._acks.append(PolicyAck(version=out.version, accepted=True))
            elif out.reason.startswith("superseded"):
                self._acks.append(
                    PolicyAck(
                        version=out.version,
                        accepted=False,
                        refusal="superseded",
                        reason=out.reason,
                    )
                )
            else:
                self._refuse_version(out.version, "unsafe", out.reason)

    def _refuse(self, p: Policy, refusal: str, reason: str) -> None:
        self._refuse_version(p.version, refusal, reason)

    def _refuse_version(self, version: int, refusal: str, reason: str) -> None:
        self._acks.append(
            PolicyAck(version=version, accepted=False, refusal=refusal, reason=reason)
        )
        self._refusals_unreported += 1
        now = time.monotonic()
        if now >= self._next_refusal_event:  # a flood of refusals is no flood of events or logs
            self._next_refusal_event = now + REFUSAL_EVENT_INTERVAL
            more = self._refusals_unreported - 1
            self._refusals_unreported = 0
            also = f" (and {more} more refused since the last report)" if more else ""
            log.warning("policy %d refused: %s%s", version, reason, also)
            self._event("policy_rejected", f"policy {version}: {reason}{also}")

    # -- after the cycle ------------------------------------------------------------

    def publish(self) -> None:
        t0 = time.perf_counter_ns()
        core = self.core
        bus = self.bus
        if self._acks:
            for ack in self._acks:
                self.outbox.send(ack)
            self._acks.clear()
        if core.phase is not self._phase:
            kind = "fault" if core.phase is Phase.FAULT else "transition"
            detail = f"{self._phase.value} → {core.phase.value}"
            if core.phase is Phase.FAULT and core.gate.latched is not None:
                detail += f": {core.gate.latched.detail}"
            self._phase = core.phase
            self._event(kind, detail)
        if core.refusals != self._refusals:  # each refusal, even the same one again
            self._refusals = core.refusals
            if core.refusal:
                self._event("refused", core.refusal)
        rejected = self._commands.rejected + self._policies.rejected + self._stops.rejected
        if rejected != self._rejected_seen and self._count % self.state_every == 0:
            self._rejected_seen = rejected
            reasons = [
                r
                for r in (
                    self._commands.last_reason,
                    self._policies.last_reason,
                    self._stops.last_reason,
                )
                if r
            ]
            self._event("message_rejected", f"{rejected} rejected so far; last: {reasons[-1]}")
        if self._finished:
            for rec in self._finished:
                self.outbox.send(rollout_from_record(rec, core.config.period))
            self._finished.clear()
        if self._count % self.state_every == 0:
            bus.send(self._state())  # best effort, never blocks: the next one supersedes it
        tracker = self._tracker
        if tracker is not None and tracker.fresh:  # a frame was taken in this cycle
            tracker.fresh = False
            bus.send(
                Observation(
                    frame=tracker.frame,
                    captured_at=tracker.captured_at,
                    bodies=tracker.bodies,
                    positions=tracker.positions,
                    tracked=tracker.tracked,
                )
            )
        self._count += 1
        i = self.io_count % self.io_ns.size
        self.io_ns[i] = self._t_poll + self._t_slack + time.perf_counter_ns() - t0
        self._t_slack = 0
        self.io_count += 1

    def _state(self) -> State:
        core = self.core
        executing = core.phase in (Phase.EXECUTING, Phase.SETTLING)
        stats = core.stats
        last = stats.lateness_ns[(stats.cycles - 1) % stats.lateness_ns.size] if stats.cycles else 0
        return State(
            phase=core.phase.value,
            rollout=core.rollouts,
            executing=executing,
            rollout_time=max(core.time - core.execution_start, 0.0)
            if core.rollouts or executing
            else 0.0,
            sample=core.executor.index,
            robot_time=core.time,
            version=core.executor.version,
            q=core.state.q,
            q_target=core.executor.q_target,
            q_command=core.command,
            x_task=core.executor.x_task,
            lateness_us=float(last) / 1e3,
            missed=stats.missed,
            fault="" if core.gate.latched is None else core.gate.latched.detail,
            learner_alive=self.learner_alive,
            estops=self._estops_seen,
        )

    def _event(self, kind: str, detail: str) -> None:
        self.outbox.send(Event(kind=kind, phase=self.core.phase.value, detail=detail))

    def close(self) -> dict[str, int]:
        """Flush the outbox (before the session closes); returns what it sent and dropped."""
        self.outbox.close()
        return self.outbox.summary()

    def _on_rollout(self, record: RolloutRecord) -> None:
        self._finished.append(record)

    def io_summary(self) -> dict[str, float | dict[str, float]]:
        n = min(self.io_count, self.io_ns.size)
        if n == 0:
            return {"iterations": 0}
        us = self.io_ns[:n] / 1e3
        p50, p99 = np.percentile(us, [50, 99])
        out: dict[str, float | dict[str, float]] = {
            "iterations": n,
            "p50_us": float(p50),
            "p99_us": float(p99),
            "max_us": float(us.max()),
        }
        k = min(self.taken_count, self.taken_us.size)
        if k:
            taken = self.taken_us[:k]
            out["correction_put_to_taken_us"] = {
                "n": k,
                "p50": float(np.percentile(taken, 50)),
                "p99": float(np.percentile(taken, 99)),
                "max": float(taken.max()),
            }
        return out
