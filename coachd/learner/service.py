"""The learner process's state machine: plans roll-outs, applies advice, evaluates records.

Per roll-out (Alg. 4, :class:`~coachd.learning.hybrid.HybridLearner`):

1. plan it (PS noise or COACH), give it a new policy version, checkpoint,
   publish it; the daemon previews it and (in ``auto`` mode) runs it;
2. during a COACH roll-out, each advice — stamped with the client's clock —
   is mapped onto roll-out time through the daemon's state stream
   (``rollout_time + (pressed_at − state stamp)``), credited over the
   samples the state stream showed (Alg. 2), and the corrected weights go
   out as the next version; advice that piles up is applied together and
   published once;
3. the roll-out record arrives; after a grace of ``delay_max`` for advice
   still in flight, its cost is evaluated on the executor's joint path,
   the step-wise parameters [w_m]_t are rebuilt from the version used at
   each cycle, and the sample goes to the Policy Search update.

Every change is checkpointed before it is published, so whatever the daemon
acknowledged is on disk; a restarted learner resumes from the checkpoint.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from coachd.bus.messages import (
    Advice,
    AdviceResult,
    Command,
    Event,
    Observation,
    Plan,
    Policy,
    PolicyAck,
    Progress,
    Rollout,
    State,
)
from coachd.bus.session import Bus, RateLimit
from coachd.errors import ParameterError
from coachd.learner.checkpoint import (
    CheckpointError,
    CorrectionJournal,
    load_checkpoint,
    pack_array,
    save_checkpoint,
    unpack_array,
)
from coachd.learner.observations import ObservedRollout
from coachd.learner.setup import LearningSetup
from coachd.learning.coach import Coach, CoachConfig
from coachd.learning.experiment import make_updater
from coachd.learning.hybrid import MAX_REJECTIONS, HybridLearner, RolloutMode
from coachd.learning.policy_search.base import Sample
from coachd.learning.reaction import DelayWindowEstimator, RolloutRecord
from coachd.learning.trajectory import Trajectory

log = logging.getLogger("coachd.learner")
METHODS = ("hybrid", "ps", "coach")
# corrections go out at once, but at most this often: a flood of advice is applied in
# full and published as one version per interval (each version costs the daemon a preview)
MIN_CORRECTION_INTERVAL = 0.005
# a started roll-out whose record has not come back this long after its planned duration
# (a daemon killed mid roll-out, a lost record, this process stopped) is planned again
ROLLOUT_MARGIN = 5.0
ADVICE_RATE, ADVICE_BURST = 50.0, 20.0  # per sender: presses/s sustained, at once
# per sender: tracker frames/s (a 120-360 Hz motion-capture system) sustained, at once
OBSERVATION_RATE, OBSERVATION_BURST = 400.0, 100.0
# presses kept per roll-out for the credit-window estimator (a flood is not replayed)
MAX_RECORDED_PRESSES = 64


@dataclass
class _Plan:
    index: int
    mode: RolloutMode
    versions: dict[int, np.ndarray]  # every version published for this roll-out
    weights: np.ndarray  # current (corrected) weights
    advised: bool = False  # advice was used: a COACH update applied (PS: to its end weights)
    corrections: int = 0
    started: bool = False  # the daemon executes one of its versions
    started_at: float = 0.0  # monotonic time it was last seen executing
    refused: set[int] = field(default_factory=set)  # versions the daemon refused
    # every press of this roll-out on its time axis (the delay-window estimator replays them)
    presses: list[tuple[float, np.ndarray]] = field(default_factory=list)
    # what became of each press (kept in the learning curve and the skill file)
    advice: list[dict[str, Any]] = field(default_factory=list)


class LearnerService:
    def __init__(
        self,
        setup: LearningSetup,
        bus: Bus,
        *,
        method: str = "hybrid",
        seed: int = 0,
        checkpoint: Path | None = None,
        resend_after: float = 1.0,
        rollout_margin: float = ROLLOUT_MARGIN,
    ):
        if method not in METHODS:
            raise ParameterError(f"method {method!r}: use one of {METHODS}")
        self.setup = setup
        self.bus = bus
        self.method = method
        self.seed = seed
        self.checkpoint_path = checkpoint
        self.resend_after = resend_after
        self.rollout_margin = rollout_margin
        p = setup.primitive
        self.primitive = p
        self.rng = np.random.default_rng(seed)
        settings = setup.settings
        self.learner = HybridLearner(
            p.layout,
            make_updater(p, settings),
            replace(settings.hybrid, human_guidance=method != "ps"),
            policy_cost=self._policy_cost,
        )
        self.coach = setup.coach() if method != "ps" else None
        self.grace = settings.coach.delay_max
        # a person who skipped calibration: the credit window is estimated from the roll-outs
        self.window_estimator = (
            DelayWindowEstimator(
                lambda cfg: _with_config(setup.coach(), cfg), self._policy_cost, settings.coach
            )
            if self.coach is not None and settings.delay_window == "online"
            else None
        )
        self.window_source = "online" if self.window_estimator is not None else "fixed"
        if self.coach is not None:
            lo, hi = self.coach.credit_window
            how = "online estimate, starting from" if self.window_estimator else "fixed"
            log.info("credit window %s %.0f-%.0f ms", how, 1000 * lo, 1000 * hi)
        self._pending_coach: CoachConfig | None = None  # a reload, applied between roll-outs
        self.version = 0
        self.plan: _Plan | None = None
        self.carry = p.weights.copy()  # method "coach": weights carried between roll-outs
        self.initial_cost = self._policy_cost(p.weights)
        self.policy_cost = self.initial_cost
        self.history: list[dict[str, Any]] = []
        self.guidance_disabled = False
        self.last_state: State | None = None
        self._finishing: Rollout | None = None
        self._finish_at = 0.0
        self._plan_sent_at = 0.0
        self._unsent = False
        self._unsent_fresh = False  # the unsent plan's version was never published
        self._acked: set[int] = set()
        self._dirty = False
        self._last_correction = 0.0
        self.rejected_plans = 0
        self._consecutive_rejections = 0
        self._accepted_carry = p.weights.copy()
        self.stale_records = 0
        self.dropped_advice = 0
        self.resumed = False
        self._journal_file: CorrectionJournal | None = None
        self._daemons = bus.presence("daemon")
        self._daemons_seen: set[str] = set()  # liveliness token keys: one per daemon process
        # a client that starts after a roll-out's policy went out is told which roll-out runs
        self._clients = bus.presence("client")
        self._clients_seen: set[str] = set()
        self._advice_rate = RateLimit(ADVICE_RATE, ADVICE_BURST)
        # who may put advice, as the hub's access control proved it: the robot's client
        # identity (a message's own sender field is only what the sender claims)
        sec = bus.config.security
        self.advice_identity = f"{bus.config.robot}-client" if sec.enabled and sec.acl else None
        # a task whose cost needs tracked bodies (ball-in-a-cup): their frames, per roll-out
        self.observed = (
            ObservedRollout(setup.task)  # type: ignore[arg-type]
            if hasattr(setup.task, "cost_from_frames")
            else None
        )
        kinds: tuple[type, ...] = (State, Advice, Rollout, PolicyAck, Command)
        limits: dict[type, RateLimit] = {Advice: self._advice_rate}
        if self.observed is not None:
            kinds += (Observation,)
            limits[Observation] = RateLimit(OBSERVATION_RATE, OBSERVATION_BURST)
        self._box = bus.mailbox(*kinds, limits=limits)
        self.ignored_acks = 0
        self.stalled_rollouts = 0
        self._next_drop_report = 0.0
        self._reported_drops = 0
        for cls in (Policy, Progress, AdviceResult, Event, Plan):
            bus.publisher(cls)

    # -- life -----------------------------------------------------------------------

    def start(self) -> None:
        self._daemons.poll()
        self._daemons_seen |= self._daemons.members
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            try:
                self._restore()
            except CheckpointError:
                raise
            except ParameterError as exc:  # of another profile or method
                raise CheckpointError(str(exc)) from None
            except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
                raise CheckpointError(
                    f"{self.checkpoint_path}: inconsistent checkpoint or journal "
                    f"({type(exc).__name__}: {exc}); move it away to start afresh"
                ) from None
            self.resumed = True
            log.info(
                "resumed from %s: roll-out %d, version %d",
                self.checkpoint_path,
                self.learner.rollouts,
                self.version,
            )
            # offer the plan again (as a new version) unless the daemon is running it
            self._unsent = self.plan is not None and not self._unsent_fresh
        else:
            self._plan_next()

    @property
    def rollouts(self) -> int:
        return len(self.history)

    def step(self, timeout: float = 0.02) -> None:
        """Handle what arrived within ``timeout`` s, then the timers."""
        msg = self._box.get(timeout)
        budget = time.monotonic() + 0.002  # a flood must not starve the timers and flushes
        while msg is not None:
            self._dispatch(msg)
            if time.monotonic() > budget:
                break
            msg = self._box.get(0.0)
        self._tick()

    def _dispatch(self, msg: object) -> None:
        if isinstance(msg, State):
            self._on_state(msg)
        elif isinstance(msg, Advice):
            self._on_advice(msg)
        elif isinstance(msg, Rollout):
            self._on_rollout(msg)
        elif isinstance(msg, PolicyAck):
            self._on_ack(msg)
        elif isinstance(msg, Command):
            self._on_command(msg)
        elif isinstance(msg, Observation) and self.observed is not None:
            self.observed.add(msg)

    def _tick(self) -> None:
        now = time.monotonic()
        if self._dirty and now - self._last_correction >= MIN_CORRECTION_INTERVAL:
            self._last_correction = now
            self._publish_correction()
        if self._finishing is not None and now >= self._finish_at:
            self._finish()
        plan = self.plan
        self._report_drops(now)
        self._greet_clients(plan)
        changed = self._daemons.poll()
        members = self._daemons.members
        restarted = changed and bool(self._daemons_seen) and bool(members - self._daemons_seen)
        self._daemons_seen |= members  # a token key names one daemon process
        if changed and plan is not None and self._daemons.alive:
            if restarted and plan.started and self._finishing is None:
                # a new daemon process never ran it to its end: its record will not come
                self._stalled(plan, "the daemon restarted while running it")
                return
            self._plan_sent_at = 0.0  # a daemon (re)appeared: offer the plan again now
        if (
            plan is not None
            and plan.started
            and self._finishing is None
            and now - plan.started_at > self.primitive.times[-1] + self.rollout_margin
        ):
            self._stalled(plan, f"no record {self.rollout_margin:g} s after its planned end")
            return
        if (
            plan is not None
            and self._unsent
            and self.last_state is not None
            and self._daemons.alive
        ):
            st = self.last_state
            if st.executing and st.version in plan.versions:
                plan.started, self._unsent = True, False  # a resumed learner: it runs already
                plan.started_at = now
            else:  # the daemon is up and its state reaches us: so will this
                self._publish_plan(again=self.resumed and not self._unsent_fresh)
        elif (
            plan is not None
            and self._finishing is None
            and not plan.started
            and max(plan.versions) not in self._acked
            and now - self._plan_sent_at > self.resend_after
        ):
            st = self.last_state
            if st is not None and st.executing and st.version in plan.versions:
                plan.started = True  # it is running already (a resumed learner)
                plan.started_at = now
            else:
                self._publish_plan(again=True)

    def _greet_clients(self, plan: _Plan | None) -> None:
        """A client that appeared learns the planned roll-out (it missed its policy)."""
        if not self._clients.poll():
            return
        members = self._clients.members
        new, self._clients_seen = members - self._clients_seen, set(members)
        if new and plan is not None:
            self.bus.send(
                Plan(version=min(plan.versions), rollout=plan.index, mode=plan.mode.value)
            )

    def _stalled(self, plan: _Plan, why: str) -> None:
        """A started roll-out that will not come back: plan it again (the record is lost)."""
        self.stalled_rollouts += 1
        log.warning("roll-out %d did not come back (%s): planned again", plan.index, why)
        self._progress(plan, completed=False, cost=None)
        self.plan = None
        self._plan_next(replan=True)

    def _report_drops(self, now: float) -> None:
        """Rate-limited advice and ignored acks: one log line per second at most."""
        drops = self._advice_rate.dropped + self.ignored_acks
        if drops != self._reported_drops and now >= self._next_drop_report:
            self._next_drop_report = now + 1.0
            self._reported_drops = drops
            log.warning(
                "dropped so far: %d advice over the rate limit, %d unexpected acks",
                self._advice_rate.dropped,
                self.ignored_acks,
            )

    # -- messages -------------------------------------------------------------------

    def _on_state(self, st: State) -> None:
        self.last_state = st
        plan = self.plan
        if plan is None or st.version not in plan.versions:
            return
        if st.executing:
            plan.started = True
            plan.started_at = time.monotonic()  # still running: the stall clock restarts
            if self.observed is not None:
                self.observed.on_state(st)
        # PS roll-outs too: a press then corrects the weights that roll-out ran (after it)
        if st.phase == "executing" and self.coach is not None:
            i = min(max(st.sample - 1, 0), self.primitive.n_samples - 1)  # the sample just run
            out = st.q_target if self.setup.space == "joint" else self.setup.to_task(st.x_task)
            self.coach.record(st.rollout_time, self.primitive.features[i], out)

    def _on_advice(self, adv: Advice) -> None:
        plan, st = self.plan, self.last_state
        if plan is None or st is None or not plan.started:
            self.dropped_advice += 1
            log.info("advice from %s dropped: no roll-out running", adv.sender)
            self._answer(adv, "refused", "no roll-out running")
            return
        t = st.rollout_time + (adv.pressed_at - st.stamp)
        if self.coach is None:  # method "ps": advice is never applied
            self._answer(adv, "noted", "method ps: advice is not applied", plan, t)
            return
        if len(plan.presses) < MAX_RECORDED_PRESSES:  # bounded, whatever arrives
            plan.presses.append((t, adv.h.astype(float)))
        outcome = self.coach.advise(t, adv.h.astype(float))
        if outcome is None:
            why = f"{t:.2f} s into the roll-out is outside its credit window"
            self._answer(adv, "too_late" if t > 0 else "refused", why, plan, t)
            return
        plan.advised = True  # a COACH update was applied: guidance is on next time
        plan.weights = plan.weights + outcome.delta_w
        plan.corrections += 1
        if plan.mode is not RolloutMode.COACH:
            # Alg. 4 never mixes exploration sources: a PS movement is not changed; the
            # correction goes to the weights it ran, and the next (guided) roll-out starts there
            self._answer(adv, "applied", f"credited at {t:.2f} s, from the next roll-out", plan, t)
            self._journal(plan, added=None)
            return
        self._answer(adv, "applied", f"credited at {t:.2f} s", plan, t)
        if self._finishing is None and st.phase == "executing":  # the daemon uses it at once
            self._dirty = True
        else:
            self._journal(plan, added=None)  # after the end: only [w_m]_T changes

    def _answer(
        self,
        adv: Advice,
        outcome: str,
        detail: str,
        plan: _Plan | None = None,
        t: float | None = None,
    ) -> None:
        """Tell the client what became of its press (shown to the person who pressed),
        and keep it in the roll-out's advice history (bounded, whatever arrives)."""
        if plan is not None and t is not None and len(plan.advice) < MAX_RECORDED_PRESSES:
            plan.advice.append(
                {
                    "t": round(float(t), 4),  # s into the roll-out (the learner's mapping)
                    "h": [int(v) for v in adv.h],  # per task dimension: -1, 0, +1
                    "outcome": outcome,  # applied | noted | too_late | refused
                    "credited": outcome == "applied",
                    "source": adv.source,  # the client's kind, as it says
                    "sender": adv.sender,  # the process, as it says
                    "identity": self.advice_identity,  # proven by the bus; None: unsecured
                }
            )
        self.bus.send(
            AdviceResult(
                pressed_at=adv.pressed_at,
                source=adv.source,
                outcome=outcome,
                rollout=-1 if plan is None else plan.index,
                mode="" if plan is None else plan.mode.value,
                detail=detail,
            )
        )

    def _publish_correction(self) -> None:
        plan = self.plan
        self._dirty = False
        if plan is None or self._finishing is not None:
            return
        self.version += 1
        plan.versions[self.version] = plan.weights.copy()
        # written before it is published (a crash of this process cannot lose it), and on
        # disk before this thread handles the daemon's ack: the fdatasync (0.4 ms, more with
        # the disk busy) runs while the policy travels and is planned, not before it leaves
        self._journal(plan, added=self.version, sync=False)
        self._send_policy(plan, correction=True)
        if self._journal_file is not None:
            self._journal_file.sync()

    def _send_policy(self, plan: _Plan, *, correction: bool) -> None:
        self.bus.send(
            Policy(
                version=self.version,
                rollout=plan.index,
                mode=plan.mode.value,
                correction=correction,
                weights=self.setup.to_robot_weights(plan.weights),
            )
        )

    def _on_rollout(self, rec: Rollout) -> None:
        plan = self.plan
        used = set(np.unique(rec.version[~rec.settling]).tolist()) if rec.t.size else set()
        if plan is None or not used or not used <= set(plan.versions) or self._finishing:
            self.stale_records += 1
            log.info("roll-out record %d is not of the current plan: ignored", rec.index)
            return
        self._finishing = rec
        self._finish_at = time.monotonic() + self.grace

    def _on_ack(self, ack: PolicyAck) -> None:
        plan = self.plan
        if ack.version > self.version or (
            plan is not None and ack.version not in plan.versions and not ack.accepted
        ):
            self.ignored_acks += 1  # never sent by this learner, or of an earlier plan
            return
        if ack.accepted:
            self._acked.add(ack.version)
            if plan is not None and ack.version == min(plan.versions):
                self._consecutive_rejections = 0
                if plan.mode is RolloutMode.COACH:
                    self._accepted_carry = plan.versions[ack.version].copy()
            return
        if plan is None or ack.refusal == "superseded":
            return
        if ack.refusal == "stale":
            return  # a re-send of something the daemon already has
        if ack.version in plan.refused or ack.version in self._acked:
            self.ignored_acks += 1  # answered before: a duplicate or a forgery
            return
        log.warning("policy %d refused by the daemon: %s", ack.version, ack.reason)
        plan.refused.add(ack.version)
        if ack.version == min(plan.versions):  # the plan itself: plan the roll-out anew
            self.rejected_plans += 1
            self._consecutive_rejections += 1
            if plan.mode is RolloutMode.COACH:
                # the corrected weights it carried are unsafe: continue from the PS mean
                self.learner.drop_carry()
                self.carry = self._accepted_carry.copy()
            self.plan = None
            self._plan_next(replan=True)
        elif ack.refusal == "unsafe":
            # fall back to the newest version the daemon accepted; the refused one stays in
            # plan.versions (a record naming it is still evaluated, never a KeyError)
            ok = [v for v in plan.versions if v in self._acked and v not in plan.refused]
            plan.weights = plan.versions[max(ok) if ok else min(plan.versions)].copy()
            self._save()
        # "not_executing": it came after the end and stays in [w_m]_T only

    def _on_command(self, cmd: Command) -> None:
        if cmd.name == "guidance_on":
            self.guidance_disabled = False
            self.learner.config = replace(self.learner.config, human_guidance=self.method != "ps")
            self.learner.human_guidance = True
        elif cmd.name == "guidance_off":
            self.guidance_disabled = True
            self.learner.config = replace(self.learner.config, human_guidance=False)
            self.learner.human_guidance = False
        else:
            return
        log.info("%s from %s", cmd.name, cmd.sender)
        self._save()
        on = self.learner.human_guidance  # as the next Progress will say
        self.bus.send(Event(kind="guidance", detail="on" if on else "off"))

    # -- roll-out bookkeeping -------------------------------------------------------------

    def request_coach(self, config: CoachConfig) -> None:
        """New COACH constants (a SIGHUP reload): taken before the next roll-out is planned."""
        self._pending_coach = config

    def _plan_next(self, *, replan: bool = False) -> None:
        if self._pending_coach is not None:
            cfg, self._pending_coach = self._pending_coach, None
            if self.coach is not None:
                self.coach.reconfigure(cfg)
            self.grace = cfg.delay_max
            log.info("COACH constants from the reloaded profile: %s", cfg)
        index = self.learner.rollouts if self.method != "coach" else self.rollouts
        if self._consecutive_rejections >= MAX_REJECTIONS:
            # noise keeps leaving the limits: run the noise-free mean (previewed safe before)
            mode, weights = RolloutMode.POLICY_SEARCH, self.learner.mean_weights.copy()
            if self.method == "coach":
                mode, weights = RolloutMode.COACH, self._accepted_carry.copy()
        elif self.method == "coach":
            mode, weights = RolloutMode.COACH, self.carry.copy()
        else:
            planned = self.learner.plan(self.rng)
            mode, weights = planned.mode, planned.weights.copy()
        if self.coach is not None:
            self.coach.begin_rollout()
        if self.observed is not None:
            self.observed.begin()
        self.version += 1
        self.plan = _Plan(index, mode, {self.version: weights.copy()}, weights)
        if self.last_state is not None and self._daemons.alive:
            self._publish_plan()
        else:  # wait until the daemon is seen, or the plan may be lost before routes exist
            self._save()
            self._unsent = self._unsent_fresh = True
        log.info(
            "roll-out %d planned: %s, version %d%s",
            index,
            mode.value,
            self.version,
            " (re-planned)" if replan else "",
        )

    def _publish_plan(self, *, again: bool = False) -> None:
        plan = self.plan
        assert plan is not None
        if again:  # same parameters, a new version (the daemon may have missed or lost it)
            self.version += 1
            plan.versions[self.version] = plan.weights.copy()
        self._save()
        self._unsent = self._unsent_fresh = False
        self._plan_sent_at = time.monotonic()
        self._send_policy(plan, correction=False)

    def _finish(self) -> None:
        rec, plan = self._finishing, self.plan
        self._finishing = None
        assert rec is not None and plan is not None
        p = self.primitive
        executed = ~rec.settling
        n = int(executed.sum())
        if not rec.completed or n != p.n_samples:
            log.warning(
                "roll-out %d ended early (%d of %d samples): planned again",
                plan.index,
                n,
                p.n_samples,
            )
            self._progress(plan, completed=False, cost=None)
            self.plan = None
            self._plan_next(replan=True)
            return
        versions = rec.version[executed]
        params = np.stack([p.layout.flatten(plan.versions[int(v)]) for v in versions])
        path = self._executed_path(rec, executed)
        if self.observed is not None:  # the tracker's view of the roll-out (the paper's)
            try:
                cost = self.observed.cost(p.n_samples)
            except ParameterError as exc:
                log.warning("roll-out %d has no cost (%s): planned again", plan.index, exc)
                self._progress(plan, completed=False, cost=None)
                self.plan = None
                self._plan_next(replan=True)
                return
        else:
            cost = self.setup.task.evaluate(_trajectory(p.times, path))
        self._estimate_window(plan, path)
        sample = Sample(params, cost.step_costs, guided=plan.mode is RolloutMode.COACH)
        if self.method == "coach":
            self.carry = plan.weights.copy()
            self.policy_cost = self._policy_cost(self.carry)
        else:
            updated = self.learner.finish(
                sample,
                advice_used=plan.advised and not self.guidance_disabled,
                final_weights=plan.weights,
            )
            if updated:
                self.policy_cost = self._policy_cost(self.learner.mean_weights)
        self._progress(plan, completed=True, cost=cost)
        self.plan = None
        self._plan_next()

    def _estimate_window(self, plan: _Plan, path: np.ndarray) -> None:
        est, coach = self.window_estimator, self.coach
        if est is None or coach is None or not plan.presses:
            return
        start = plan.versions[min(plan.versions)]
        record = RolloutRecord(
            self.primitive.times, self.primitive.features, path, plan.presses, start
        )
        changed = est.observe(record)
        if changed is not None:
            lo, hi = changed
            coach.reconfigure(replace(coach.config, delay_min=lo, delay_max=hi))
            self.grace = hi
            log.info(
                "credit window now %.0f-%.0f ms (online estimate from %d presses)",
                1000 * lo,
                1000 * hi,
                est.presses,
            )

    def _executed_path(self, rec: Rollout, executed: np.ndarray) -> np.ndarray:
        if self.setup.space == "joint":
            return rec.q_target[executed]
        return self.setup.to_task(rec.x_task[executed])

    def _policy_cost(self, weights: np.ndarray) -> float:
        return float(self.setup.task.evaluate(self.primitive.rollout(weights)).total)

    def _progress(self, plan: _Plan, *, completed: bool, cost: Any) -> None:
        total = float(cost.total) if cost is not None else 0.0
        comps = (
            {k: float(v) for k, v in cost.component_totals().items()} if cost is not None else {}
        )
        if cost is not None and self.observed is not None:
            comps.update(self.observed.outcome_components())  # e.g. caught, peak_height
        entry = {
            "rollout": plan.index,
            "mode": plan.mode.value,
            "completed": completed,
            "rollout_cost": total,
            "policy_cost": self.policy_cost,
            "relative_cost": self.relative_cost,
            "corrections": plan.corrections,
            "advised": plan.advised,
            "advice": plan.advice,
            "updates": self.learner.n_updates,
            "versions": len(plan.versions),
            "wall_time": time.time(),
        }
        if completed:
            self.history.append(entry)
        self._save()
        self.bus.send(
            Progress(
                rollout=self.rollouts,
                updates=self.learner.n_updates,
                mode=plan.mode.value,
                completed=completed,
                rollout_cost=total,
                policy_cost=self.policy_cost,
                initial_cost=self.initial_cost,
                corrections=plan.corrections,
                guidance=self.learner.human_guidance,
                version=self.version,
                components=comps,
            )
        )

    # -- checkpoint -----------------------------------------------------------------------

    def _journal(self, plan: _Plan, added: int | None, *, sync: bool = True) -> None:
        if self.checkpoint_path is None:
            return
        if self._journal_file is None:
            self._journal_file = CorrectionJournal(self._journal_path)
        self._journal_file.append(
            {
                "plan": min(plan.versions),
                "version": self.version,
                "added": added,
                "weights": pack_array(plan.weights),
                "nu": pack_array(self.coach.model.nu) if self.coach is not None else None,
                "corrections": plan.corrections,
            },
            sync=sync,
        )

    def _replay_journal(self) -> None:
        plan = self.plan
        assert self.checkpoint_path is not None
        for rec in CorrectionJournal.read(self._journal_path):
            if plan is None or rec["plan"] != min(plan.versions) or rec["version"] < self.version:
                continue  # already in the checkpoint, or of an earlier plan
            plan.weights = unpack_array(rec["weights"])
            if rec["added"] is not None:
                plan.versions[int(rec["added"])] = plan.weights.copy()
            if rec["nu"] is not None and self.coach is not None:
                self.coach.model.nu[:] = unpack_array(rec["nu"])
            plan.corrections = int(rec["corrections"])
            plan.advised = True
            self.version = max(self.version, int(rec["version"]))

    @property
    def _journal_path(self) -> Path:
        assert self.checkpoint_path is not None
        return self.checkpoint_path.with_name(self.checkpoint_path.name + ".journal")

    def _save(self) -> None:
        if self.checkpoint_path is None:
            return
        if self._journal_file is None:
            self._journal_file = CorrectionJournal(self._journal_path)
        arrays = self.learner.state_arrays()
        arrays["carry"] = self.carry
        if self.coach is not None:
            arrays["coach.nu"] = self.coach.model.nu
        plan = self.plan
        if plan is not None:
            arrays["plan.weights"] = plan.weights
            for v, w in plan.versions.items():
                arrays[f"plan.version.{v}"] = w
        meta = {
            "profile": self.setup.profile,
            "method": self.method,
            "seed": self.seed,
            "version": self.version,
            "rng": self.rng.bit_generator.state,
            "initial_cost": self.initial_cost,
            "policy_cost": self.policy_cost,
            "guidance_disabled": self.guidance_disabled,
            "history": self.history,
            "plan": None
            if plan is None
            else {
                "index": plan.index,
                "mode": plan.mode.value,
                "advised": plan.advised,
                "corrections": plan.corrections,
                "advice": plan.advice,
            },
        }
        save_checkpoint(self.checkpoint_path, arrays, json.loads(json.dumps(meta)))
        self._journal_file.clear()  # everything it held is in the checkpoint now

    def _restore(self) -> None:
        assert self.checkpoint_path is not None
        arrays, meta = load_checkpoint(self.checkpoint_path)
        if meta["profile"] != self.setup.profile or meta["method"] != self.method:
            raise ParameterError(
                f"{self.checkpoint_path}: checkpoint of {meta['method']} on {meta['profile']!r}, "
                f"not {self.method} on {self.setup.profile!r}"
            )
        self.learner.load_state_arrays(arrays)
        if self.method == "ps" or meta["guidance_disabled"]:
            self.learner.config = replace(self.learner.config, human_guidance=False)
        self.carry = arrays["carry"].copy()
        if self.coach is not None and "coach.nu" in arrays:
            self.coach.model.nu[:] = arrays["coach.nu"]
        self.version = int(meta["version"])
        self.rng.bit_generator.state = meta["rng"]
        self.initial_cost = float(meta["initial_cost"])
        self.policy_cost = float(meta["policy_cost"])
        self.guidance_disabled = bool(meta["guidance_disabled"])
        self.history = list(meta["history"])
        pm = meta["plan"]
        if pm is not None:
            versions = {
                int(k.rsplit(".", 1)[1]): v.copy()
                for k, v in arrays.items()
                if k.startswith("plan.version.")
            }
            self.plan = _Plan(
                pm["index"],
                RolloutMode(pm["mode"]),
                versions,
                arrays["plan.weights"].copy(),
                pm["advised"],
                pm["corrections"],
                advice=list(pm.get("advice", [])),  # a checkpoint written before it was kept
            )
            if self.coach is not None:
                self.coach.begin_rollout()
            self._replay_journal()
        else:
            self._plan_next()

    @property
    def relative_cost(self) -> float:
        """The policy's cost over the first one's; 1 for a task without cost (advice only)."""
        if self.initial_cost != 0:
            return self.policy_cost / self.initial_cost
        return 1.0

    def summary(self) -> dict[str, Any]:
        return {
            "rollouts": self.rollouts,
            "updates": self.learner.n_updates,
            "version": self.version,
            "initial_cost": self.initial_cost,
            "policy_cost": self.policy_cost,
            "relative_cost": self.relative_cost,
            "rejected_plans": self.rejected_plans,
            "stale_records": self.stale_records,
            "dropped_advice": self.dropped_advice,
            "rejected_messages": self._box.rejected,
            "resumed": self.resumed,
            "stalled_rollouts": self.stalled_rollouts,
            "ignored_acks": self.ignored_acks,
            "rate_limited_advice": self._advice_rate.dropped,
            "credit_window_s": list(self.coach.credit_window) if self.coach is not None else None,
            "credit_window_source": self.window_source,
            "observations": None if self.observed is None else self.observed.received,
        }


def _trajectory(t: np.ndarray, x: np.ndarray) -> Trajectory:
    """The executor's path with derivatives by central differences (as recorded)."""
    dt = float(t[1] - t[0])
    xd = np.gradient(x, dt, axis=0)
    return Trajectory(t, x, xd, np.gradient(xd, dt, axis=0))


def _with_config(coach: Coach, config: CoachConfig) -> Coach:
    coach.reconfigure(config)
    return coach
